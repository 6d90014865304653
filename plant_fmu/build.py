"""Build this repo's FMUs from their C sources: gcc against the FMI headers fmpy ships, zip, validate.

Each model folder under ``plant_fmu/fmus/`` holds ``model.c``, ``model.h`` and ``modelDescription.xml``;
``fmus/common/`` holds the layers they share: ``fmi2_cs.c`` (FMI 2.0 co-simulation, and Model Exchange for a
model that gives its derivatives) and ``fmi3_cs.c`` (FMI 3.0 co-simulation), both on ``model_api.h``. VARIANTS
are other builds of a model folder: another layer and model description around the same ``model.c``. The
``.fmu`` carries its sources under ``sources/`` as well as the binary, so another tool can rebuild it
(``fmpy compile``).

Beside the FMUs it builds the step library, ``build/native/``, from ``plant_fmu/native/fmi2_step.c``: not part of
any FMU, it makes an FMI 2.0 co-simulation step one call from Python (plant_fmu/plant.py uses it when it is
there, and steps through fmpy's three calls when it is not).

Run as ``python -m plant_fmu.build [--out DIR] [MODEL ...]``; ``make fmu`` calls it.
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import fmpy
from fmpy.validation import validate_fmu

from plant_fmu import native

FMUS_DIR = Path(__file__).resolve().parent / "fmus"
COMMON_DIR = FMUS_DIR / "common"
MODELS = ("quadrotor", "double_integrator")
#: Other builds of a model folder: FMU name -> (model folder, FMI layer, model description). The two double
#: integrator variants are the FMI 3.0 co-simulation and FMI 2.0 Model Exchange kinds of the same model.c; the
#: lagged point is a test fixture with foreign names for everything, once with start parameters and once with
#: none (tests/test_plant_swap.py).
VARIANTS = {
    "double_integrator_fmi3": ("double_integrator", "fmi3_cs.c", "modelDescription_fmi3.xml"),
    "double_integrator_me": ("double_integrator", "fmi2_cs.c", "modelDescription_me.xml"),
    "lagged_point": ("lagged_point", "fmi2_cs.c", "modelDescription.xml"),
    "lagged_point_unplaced": ("lagged_point", "fmi2_cs.c", "modelDescription_unplaced.xml"),
}
LAYER_HEADERS = {"fmi2_cs.c": ("fmi2_cs.h", "model_api.h"), "fmi3_cs.c": ("model_api.h",)}
DEFAULT_OUT = Path(__file__).resolve().parent.parent / "build" / "fmu"
CFLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wextra", "-fvisibility=default")


class BuildError(RuntimeError):
    """Compilation, packaging or validation of an FMU failed."""


@dataclass(frozen=True)
class FmuSources:
    """The files one FMU is built from."""

    name: str
    model_dir: Path
    layer: str = "fmi2_cs.c"  # the FMI layer in common/
    description: str = "modelDescription.xml"  # in model_dir

    @property
    def c_files(self) -> tuple[Path, ...]:
        return (COMMON_DIR / self.layer, self.model_dir / "model.c")

    @property
    def headers(self) -> tuple[Path, ...]:
        return (*(COMMON_DIR / h for h in LAYER_HEADERS[self.layer]), self.model_dir / "model.h")

    @property
    def model_description(self) -> Path:
        return self.model_dir / self.description

    def digest(self) -> str:
        """A hash of every input, so an unchanged FMU is not rebuilt."""
        h = hashlib.sha256()
        for path in (*self.c_files, *self.headers, self.model_description, Path(__file__)):
            h.update(path.name.encode())
            h.update(path.read_bytes())
        h.update(" ".join(CFLAGS).encode())
        return h.hexdigest()


def build_native(force: bool = False) -> Path:
    """Compile the step library (native.LIBRARY) with gcc; skip it when its source and flags did not change."""
    target = native.LIBRARY
    target.parent.mkdir(parents=True, exist_ok=True)
    stamp = target.with_suffix(".sha256")
    digest = hashlib.sha256(native.SOURCE.read_bytes() + " ".join(CFLAGS).encode()).hexdigest()
    if not force and target.is_file() and stamp.is_file() and stamp.read_text().strip() == digest:
        target.touch()  # up to date: tell make so
        return target
    stamp.unlink(missing_ok=True)
    partial = target.with_suffix(".part")
    gcc([*CFLAGS, "-o", str(partial), str(native.SOURCE)], "the step library")
    partial.replace(target)  # whole or not at all: a process loading it never sees half a file
    stamp.write_text(digest + "\n")
    return target


def gcc(arguments: list[str], what: str) -> None:
    """Run gcc; BuildError naming `what` if it is missing or fails; its warnings on stderr."""
    try:
        result = subprocess.run(["gcc", *arguments], capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise BuildError(f"gcc not found: install gcc to build {what}") from exc
    if result.returncode != 0:
        raise BuildError(f"gcc failed for {what}:\n{result.stderr}")
    if result.stderr.strip():
        print(result.stderr, file=sys.stderr)


def fmi_include_dir() -> Path:
    """The FMI 2.0 and 3.0 headers that fmpy ships."""
    return Path(fmpy.__file__).resolve().parent / "c-code"


def compile_binary(sources: FmuSources, target: Path) -> None:
    """Compile the shared library of one FMU with gcc."""
    gcc([*CFLAGS, "-I", str(fmi_include_dir()), "-I", str(COMMON_DIR), "-I", str(sources.model_dir),
         "-o", str(target), *map(str, sources.c_files), "-lm"], sources.name)


def package(sources: FmuSources, fmu_path: Path) -> None:
    """Compile and zip one FMU: modelDescription.xml, binaries/<platform>/, sources/."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        binary_dir = root / "binaries" / (fmpy.platform_tuple if sources.layer == "fmi3_cs.c" else fmpy.platform)
        binary_dir.mkdir(parents=True)
        compile_binary(sources, binary_dir / f"{sources.name}{fmpy.sharedLibraryExtension}")
        source_dir = root / "sources"
        source_dir.mkdir()
        for path in (*sources.c_files, *sources.headers):
            shutil.copy2(path, source_dir / path.name)
        shutil.copy2(sources.model_description, root / "modelDescription.xml")
        partial = fmu_path.with_suffix(".fmu.part")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
            for path in sorted(root.rglob("*")):
                if path.is_file():
                    archive.write(path, path.relative_to(root).as_posix())
        partial.replace(fmu_path)


def validate(fmu_path: Path) -> None:
    """Fail with every problem fmpy's validator finds."""
    problems = validate_fmu(str(fmu_path))
    if problems:
        listing = "\n".join(f"  - {p}" for p in problems)
        raise BuildError(f"{fmu_path.name} failed validation with {len(problems)} problem(s):\n{listing}")


def build(name: str, out_dir: Path = DEFAULT_OUT, force: bool = False) -> Path:
    """Build, package and validate one FMU; skip it when nothing it is made of changed."""
    if name in VARIANTS:
        folder, layer, description = VARIANTS[name]
        sources = FmuSources(name, FMUS_DIR / folder, layer, description)
    elif name in MODELS:
        sources = FmuSources(name, FMUS_DIR / name)
    else:
        raise BuildError(f"unknown FMU {name!r}: expected one of {', '.join((*MODELS, *VARIANTS))}")
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_path = out_dir / f"{name}.fmu"
    stamp = out_dir / f"{name}.sha256"
    digest = sources.digest()
    if not force and fmu_path.is_file() and stamp.is_file() and stamp.read_text().strip() == digest:
        fmu_path.touch()  # up to date: tell make so, or it would ask again on every target
        return fmu_path
    stamp.unlink(missing_ok=True)
    package(sources, fmu_path)
    validate(fmu_path)
    stamp.write_text(digest + "\n")
    return fmu_path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plant_fmu.build", description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=list(MODELS),
                        help=f"FMUs to build (default: {', '.join(MODELS)}; also {', '.join(VARIANTS)})")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: build/fmu)")
    parser.add_argument("--force", action="store_true", help="rebuild even if nothing changed")
    args = parser.parse_args(argv)
    try:
        for name in args.models:
            path = build(name, args.out, args.force)
            print(f"{path}: built and validated, 0 problems")
        print(f"{build_native(args.force)}: built")
    except BuildError as exc:
        print(f"plant_fmu.build: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
