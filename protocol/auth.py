"""Authenticated datagrams, in the manner of MAVLink 2 message signing (mavlink.io, guide "Message Signing").

A signed datagram is the codec's msgpack body framed as

    MARK (1 byte) | link (4 bytes) | stamp (8 bytes) | body | tag (TAG_SIZE = 16 bytes)

- MARK is 0xC1, the one byte msgpack never uses: a receiver without a key sees `not_msgpack`, never a message,
  and a receiver with a key tells a signed datagram from an unsigned one by its first byte.
- link is a random 32-bit id of the sending endpoint (MAVLink's 8-bit link id, widened so that the endpoints
  of one host rarely share one).
- stamp is microseconds since the Unix epoch, strictly increasing per link: the wall clock when it is ahead
  of the last stamp, the last stamp + 1 otherwise (MAVLink: 48 bits of 10 us since 2015, same rule).
- tag is HMAC-SHA256 (RFC 2104) under the 32-byte key over everything before it (mark, link, stamp and the
  whole body: type, session, seq and every field), truncated to its first 16 bytes (128 bits; NIST SP
  800-107 allows truncation to 64 bits or more). MAVLink takes 48 bits of SHA-256(key + frame) instead; the
  HMAC construction is the one made for keyed tags, and a datagram has room for 16 bytes.

Replay: a receiver remembers, for each link it heard from (at most MAX_LINKS, the least recently heard
forgotten first), the highest stamp it accepted. A stamp at or below it is a replay. A link not yet heard
from must carry a stamp within STAMP_WINDOW_S of the receiver's wall clock (MAVLink's one-minute rule), so a
datagram recorded earlier than that cannot open a stream; a datagram with the receiver's own link is a
reflection and counts as a replay. Stamps advance only after the tag checks out, so a datagram without the
key changes nothing.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

from protocol.codec import MAX_DATAGRAM
from protocol.errors import DecodeError, DropReason, EncodeError, ProtocolError

KEY_SIZE = 32  # bytes of a link key
TAG_SIZE = 16  # bytes of the truncated HMAC-SHA256 tag
MARK = 0xC1  # first byte of a signed datagram (never used by msgpack)
HEADER_SIZE = 13  # bytes: mark, link (4), stamp (8)
OVERHEAD = HEADER_SIZE + TAG_SIZE  # bytes a signature adds to a datagram
STAMP_WINDOW_S = 60.0  # s, how far from the receiver's wall clock the first stamp of a new link may be
MAX_LINKS = 64  # links whose last stamp a receiver remembers
_MARK_BYTE = bytes([MARK])
_SHA256_BLOCK = 64  # bytes, SHA-256's block: the size of HMAC's padded key
_LINK_STAMP = struct.Struct(">IQ")  # link and stamp, after the mark


class KeyFileError(ProtocolError):
    """A key file that cannot serve as a link key; the message is one line naming the file."""


def new_key() -> bytes:
    """A fresh random link key from the OS's cryptographic source."""
    return secrets.token_bytes(KEY_SIZE)


def check_key(key: bytes) -> bytes:
    """`key` as bytes, if it is KEY_SIZE bytes long; ValueError otherwise."""
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_SIZE:
        found = f"{len(key)} bytes" if isinstance(key, (bytes, bytearray)) else type(key).__name__
        raise ValueError(f"a link key is {KEY_SIZE} bytes, found {found}")
    return bytes(key)


def load_key(path: Path) -> bytes:
    """The key in `path`: a regular file of exactly KEY_SIZE bytes that neither group nor others may access
    (mode 0600 or 0400). Raises KeyFileError with a one-line message otherwise. The file is opened without
    blocking and checked through its descriptor, so a FIFO or a device cannot hang the caller."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    except OSError as exc:
        raise KeyFileError(f"{path}: --key: expected a readable key file, found {exc.strerror.lower()}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise KeyFileError(f"{path}: --key: expected a regular file, found {_file_kind(info.st_mode)}")
        mode = stat.S_IMODE(info.st_mode)
        if mode & 0o077:
            raise KeyFileError(f"{path}: --key: expected mode 0600 (no access for group or others), "
                               f"found mode {mode:04o}; run `chmod 600 {path}`")
        if info.st_size != KEY_SIZE:
            raise KeyFileError(f"{path}: --key: expected {KEY_SIZE} bytes, found {info.st_size} bytes")
        key = os.read(fd, KEY_SIZE + 1)
    finally:
        os.close(fd)
    if len(key) != KEY_SIZE:  # the file changed between fstat and read
        raise KeyFileError(f"{path}: --key: expected {KEY_SIZE} bytes, found {len(key)} bytes")
    return key


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


class LinkAuth:
    """Signs what one endpoint sends and checks what it receives, under one key.

    clock: wall-clock seconds (time.time) for the stamps; a test injects its own.
    """

    def __init__(self, key: bytes, *, link: int | None = None, clock: Callable[[], float] = time.time) -> None:
        key = check_key(key)
        # HMAC's keyed state, made once: SHA-256 with the key's inner pad and with its outer pad hashed (RFC 2104;
        # a 32-byte key is zero-padded to the 64-byte block). Each tag starts from copies of the two, which skips
        # the two compression rounds of the key that a one-shot hmac.digest does every time, and the Python
        # layer of hmac.HMAC.copy (its object and its attributes), which cost as much again
        block = key.ljust(_SHA256_BLOCK, b"\0")
        self._inner = hashlib.sha256(bytes(b ^ 0x36 for b in block))
        self._outer = hashlib.sha256(bytes(b ^ 0x5C for b in block))
        self.link = secrets.randbits(32) if link is None else link  # this endpoint's link id
        self._prefix = _MARK_BYTE + self.link.to_bytes(4, "big")
        self._clock = clock
        self._stamp = 0  # us, the last stamp sent
        self._heard: OrderedDict[int, int] = OrderedDict()  # link -> highest stamp accepted (us)

    def sign(self, body: bytes) -> bytes:
        """The signed datagram of `body`. Raises EncodeError if it would exceed MAX_DATAGRAM bytes."""
        if len(body) + OVERHEAD > MAX_DATAGRAM:
            raise EncodeError(f"signed datagram of {len(body) + OVERHEAD} bytes exceeds {MAX_DATAGRAM}")
        stamp = int(self._clock() * 1e6)
        if stamp <= self._stamp:
            stamp = self._stamp + 1
        self._stamp = stamp
        signed = self._prefix + stamp.to_bytes(8, "big") + body
        return signed + self._tag(signed)

    def _tag(self, data: bytes | memoryview) -> bytes:
        """HMAC-SHA256 of `data` under the key, truncated to TAG_SIZE bytes."""
        inner = self._inner.copy()
        inner.update(data)
        outer = self._outer.copy()
        outer.update(inner.digest())
        return outer.digest()[:TAG_SIZE]

    def open(self, data: bytes | memoryview) -> bytes | memoryview:
        """The body of a signed datagram whose tag and stamp check out. Raises DecodeError: UNSIGNED,
        BAD_TAG, REPLAY or STALE_STAMP."""
        if len(data) == 0 or data[0] != MARK:
            raise DecodeError(DropReason.UNSIGNED)
        if len(data) < OVERHEAD:
            raise DecodeError(DropReason.BAD_TAG, f"{len(data)} bytes, shorter than a signature")
        end = len(data) - TAG_SIZE
        if not hmac.compare_digest(self._tag(data[:end]), data[end:]):
            raise DecodeError(DropReason.BAD_TAG)
        link, stamp = _LINK_STAMP.unpack_from(data, 1)
        heard = self._heard
        last = heard.get(link)
        if link == self.link:
            raise DecodeError(DropReason.REPLAY, "a datagram of this endpoint's own link")
        if last is None:
            if abs(stamp - self._clock() * 1e6) > STAMP_WINDOW_S * 1e6:
                raise DecodeError(DropReason.STALE_STAMP, f"new link {link:#010x}, stamp {stamp} us")
            if len(heard) >= MAX_LINKS:
                heard.popitem(last=False)
        elif stamp <= last:
            raise DecodeError(DropReason.REPLAY, f"link {link:#010x}: stamp {stamp} <= {last}")
        heard[link] = stamp
        heard.move_to_end(link)  # the least recently heard are forgotten first
        return data[HEADER_SIZE:end]
