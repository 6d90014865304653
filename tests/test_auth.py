"""Signed datagrams (protocol/auth.py): tags, the replay window, key files, and transports that sign."""

from __future__ import annotations

import hashlib
import hmac
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from protocol import (
    KEY_SIZE,
    TAG_SIZE,
    DecodeError,
    DropReason,
    EncodeError,
    InProcessTransport,
    KeyFileError,
    LinkAuth,
    State,
    UdpEndpoint,
    decode,
    encode,
    load_key,
    new_key,
)
from protocol.auth import HEADER_SIZE, MARK, OVERHEAD, STAMP_WINDOW_S

KEY = bytes(range(KEY_SIZE))
OTHER_KEY = bytes(reversed(range(KEY_SIZE)))
NOW = 1_800_000_000.0  # s, the injected wall clock
STATE = State(0xABC, 7, 0.035, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 9.81)
BODY = encode(STATE)


def clock(start: float = NOW):
    now = [start]
    return now, (lambda: now[0])


def test_a_signed_datagram_is_the_body_framed_and_tagged_with_hmac_sha256() -> None:
    _, wall = clock()
    signer = LinkAuth(KEY, link=0x01020304, clock=wall)
    data = signer.sign(BODY)
    assert len(data) == len(BODY) + OVERHEAD == len(BODY) + 1 + 4 + 8 + TAG_SIZE
    assert data[0] == MARK and data[1:5] == bytes([1, 2, 3, 4])
    assert int.from_bytes(data[5:13], "big") == int(NOW * 1e6)  # microseconds of the wall clock
    assert data[HEADER_SIZE:-TAG_SIZE] == BODY
    # the tag, computed here from RFC 2104 with hashlib, independently of the hmac module
    inner = hashlib.sha256(bytes(b ^ 0x36 for b in KEY.ljust(64, b"\0")) + data[:-TAG_SIZE]).digest()
    outer = hashlib.sha256(bytes(b ^ 0x5C for b in KEY.ljust(64, b"\0")) + inner).digest()
    assert data[-TAG_SIZE:] == outer[:TAG_SIZE]
    # and by the standard library's HMAC, a construction the code no longer uses (it copies keyed hashlib states)
    assert data[-TAG_SIZE:] == hmac.digest(KEY, data[:-TAG_SIZE], "sha256")[:TAG_SIZE]
    receiver = LinkAuth(KEY, clock=wall)
    assert decode(receiver.open(data)) == STATE
    # an unsigned receiver never reads a signed datagram as a message
    with pytest.raises(DecodeError) as info:
        decode(data)
    assert info.value.reason is DropReason.NOT_MSGPACK


def test_stamps_increase_strictly_even_when_the_wall_clock_stands_still_or_steps_back() -> None:
    now, wall = clock()
    signer = LinkAuth(KEY, clock=wall)
    stamps = []
    for step in (0.0, 0.0, -5.0, 0.0, 10.0):
        now[0] += step
        stamps.append(int.from_bytes(signer.sign(BODY)[5:13], "big"))
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert stamps[-1] == int((NOW + 5.0) * 1e6)


def flip(data: bytes, i: int) -> bytes:
    return data[:i] + bytes([data[i] ^ 0x01]) + data[i + 1:]


@pytest.mark.parametrize("where", ["link", "stamp", "body", "tag"])
def test_any_changed_bit_fails_the_tag(where: str) -> None:
    _, wall = clock()
    data = LinkAuth(KEY, clock=wall).sign(BODY)
    i = {"link": 2, "stamp": 12, "body": HEADER_SIZE + 5, "tag": len(data) - 1}[where]
    with pytest.raises(DecodeError) as info:
        LinkAuth(KEY, clock=wall).open(flip(data, i))
    assert info.value.reason is DropReason.BAD_TAG


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda signer: BODY, DropReason.UNSIGNED),
        (lambda signer: b"", DropReason.UNSIGNED),
        (lambda signer: bytes([MARK]) + bytes(10), DropReason.BAD_TAG),
        (lambda signer: LinkAuth(OTHER_KEY).sign(BODY), DropReason.BAD_TAG),
        (lambda signer: signer.sign(BODY)[:-1], DropReason.BAD_TAG),
    ],
    ids=["unsigned", "empty", "short", "other key", "truncated"],
)
def test_datagrams_without_a_valid_signature_are_refused(make, reason: DropReason) -> None:
    signer = LinkAuth(KEY)
    with pytest.raises(DecodeError) as info:
        LinkAuth(KEY).open(make(signer))
    assert info.value.reason is reason


def test_a_replayed_or_reordered_datagram_is_refused_and_a_later_one_still_passes() -> None:
    _, wall = clock()
    signer, receiver = LinkAuth(KEY, clock=wall), LinkAuth(KEY, clock=wall)
    first, second, third = (signer.sign(BODY) for _ in range(3))
    receiver.open(first)
    receiver.open(third)
    for old in (first, second, third):  # a copy, and one overtaken by a later datagram
        with pytest.raises(DecodeError) as info:
            receiver.open(old)
        assert info.value.reason is DropReason.REPLAY
    assert decode(receiver.open(signer.sign(BODY))) == STATE


def test_a_datagram_reflected_back_to_its_sender_is_a_replay() -> None:
    endpoint = LinkAuth(KEY)
    with pytest.raises(DecodeError) as info:
        endpoint.open(endpoint.sign(BODY))
    assert info.value.reason is DropReason.REPLAY


def test_a_new_link_must_be_near_the_receivers_clock() -> None:
    now, wall = clock()
    recorded = LinkAuth(KEY, clock=wall).sign(BODY)
    now[0] += STAMP_WINDOW_S + 1.0  # the receiver's clock, over a minute later
    with pytest.raises(DecodeError) as info:
        LinkAuth(KEY, clock=wall).open(recorded)
    assert info.value.reason is DropReason.STALE_STAMP
    assert decode(LinkAuth(KEY, clock=wall).open(LinkAuth(KEY, clock=wall).sign(BODY))) == STATE


def test_links_remembered_are_bounded_and_the_oldest_is_forgotten_first() -> None:
    _, wall = clock()
    receiver = LinkAuth(KEY, clock=wall)
    signers = [LinkAuth(KEY, link=n, clock=wall) for n in range(1, 200)]
    kept = [s.sign(BODY) for s in signers]
    for data in kept:
        receiver.open(data)
    assert len(receiver._heard) == 64
    with pytest.raises(DecodeError):
        receiver.open(kept[-1])  # a remembered link: a replay
    receiver.open(kept[0])  # forgotten: taken again as a new link within the window (a documented limit)


def test_a_signed_datagram_over_the_size_limit_is_not_sent() -> None:
    with pytest.raises(EncodeError, match="signed datagram"):
        LinkAuth(KEY).sign(bytes(1400 - OVERHEAD + 1))


def key_file(tmp_path: Path, data: bytes = KEY, mode: int = 0o600) -> Path:
    path = tmp_path / "link.key"
    path.write_bytes(data)
    path.chmod(mode)
    return path


def test_a_key_file_of_32_bytes_and_mode_0600_is_read(tmp_path: Path) -> None:
    assert load_key(key_file(tmp_path)) == KEY
    assert load_key(key_file(tmp_path, mode=0o400)) == KEY


@pytest.mark.parametrize(
    ("data", "mode", "expected"),
    [
        (KEY, 0o644, "expected mode 0600 (no access for group or others), found mode 0644"),
        (KEY, 0o660, "found mode 0660"),
        (KEY[:31], 0o600, "expected 32 bytes, found 31 bytes"),
        (KEY + b"\n", 0o600, "expected 32 bytes, found 33 bytes"),
        (b"", 0o600, "expected 32 bytes, found 0 bytes"),
    ],
)
def test_a_bad_key_file_is_refused_with_one_line(tmp_path: Path, data: bytes, mode: int, expected: str) -> None:
    with pytest.raises(KeyFileError) as info:
        load_key(key_file(tmp_path, data, mode))
    message = str(info.value)
    assert "link.key: --key: " in message and expected in message and "\n" not in message


def test_a_fifo_directory_or_missing_key_file_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo, 0o600)
    for path, expected in ((fifo, "found a FIFO"), (tmp_path, "found a directory"),
                           (tmp_path / "none", "found no such file or directory")):
        with pytest.raises(KeyFileError, match=expected):
            load_key(path)


def test_fresh_keys_differ() -> None:
    keys = {new_key() for _ in range(8)}
    assert len(keys) == 8 and all(len(k) == KEY_SIZE for k in keys)


@pytest.mark.parametrize("kind", ["udp", "inprocess"])
def test_a_signing_transport_drops_and_counts_what_fails(kind: str) -> None:
    if kind == "udp":
        a, b, stranger = UdpEndpoint(auth=LinkAuth(KEY)), UdpEndpoint(auth=LinkAuth(KEY)), UdpEndpoint()
        stranger_sends = stranger.send
    else:
        a, b = InProcessTransport.pair(KEY)
        stranger_sends = None
    with a, b:
        captured = a.auth.sign(BODY)
        a.send_raw(BODY, b.address)  # unsigned
        a.send_raw(LinkAuth(OTHER_KEY).sign(BODY), b.address)  # another key
        a.send_raw(captured, b.address)  # valid: taken
        a.send_raw(captured, b.address)  # its replay
        if stranger_sends is not None:
            stranger_sends(STATE, b.address)  # unsigned, from a third socket
        a.send(STATE, b.address)  # valid: taken
        got = [b.recv(1.0), b.recv(1.0)]
        assert [g[0] for g in got] == [STATE, STATE]
        assert b.recv(0.0) is None
        expected = Counter({DropReason.UNSIGNED: 2 if stranger_sends else 1, DropReason.BAD_TAG: 1,
                            DropReason.REPLAY: 1})
        assert b.counters.dropped == expected and b.counters.received == 2
    if kind == "udp":
        stranger.close()


def test_the_plant_refuses_a_key_it_cannot_use_with_one_line_and_exit_2(quadrotor_fmu, tmp_path: Path) -> None:
    loose = key_file(tmp_path, mode=0o644)
    cases = [(["--key", str(loose)], None, "found mode 0644"),
             (["--key-stdin"], KEY[:20], "expected 32 key bytes, found 20 before the end of stdin")]
    for args, stdin, expected in cases:
        result = subprocess.run([sys.executable, "-m", "plant_fmu", "--fmu", str(quadrotor_fmu), "--port", "0", *args],
                                input=stdin or b"", capture_output=True, timeout=60)
        lines = result.stderr.decode().strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1 and expected in lines[0], result.stderr
        assert result.stdout == b""


def test_the_controller_refuses_a_loose_key_file_with_one_line_and_exit_2(tmp_path: Path) -> None:
    loose = key_file(tmp_path, mode=0o640)
    scenario = Path(__file__).resolve().parent.parent / "scenarios" / "routes" / "comparison.toml"
    result = subprocess.run([sys.executable, "-m", "planner_controller", "run", str(scenario), "--key", str(loose),
                             "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and "found mode 0640" in lines[0]
    assert not any(tmp_path.glob("comparison-*"))  # refused before any run folder

