"""Build, validate and cache FMI 2.0 co-simulation FMUs from :class:`kneecosim.fmus.spec.ModelSpec` objects.

``build_fmu(spec, out_dir)`` generates the model's C code (:mod:`kneecosim.fmus.codegen`), compiles it with the
generic wrapper ``fmus/c/fmi2_wrapper.c`` into ``binaries/linux64/<name>.so``, writes
``modelDescription.xml`` (:mod:`kneecosim.fmus.model_description`), zips everything together with the C sources
(so any FMI tool can rebuild the binary), validates the archive with ``fmpy.validation.validate_fmu``
and moves it into place atomically.

Cache: the key is a SHA-256 over everything the FMU depends on (generated C, model description, wrapper
and FMI headers, compiler identity and flags, ``spec.version``, the content of ``spec.sources``). It is
stored beside the FMU as ``<name>.fmu.key``; when it matches, the build returns at once. A lock file
serializes concurrent builds of the same model (several test sessions share ``build/fmus``).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
import subprocess
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from kneecosim.files import write_bytes_atomic, write_json_atomic
from kneecosim.fmus.codegen import GeneratedSources, generate_sources
from kneecosim.fmus.locations import binary_entry
from kneecosim.fmus.model_description import model_description_xml
from kneecosim.fmus.spec import ModelSpec

SpecFactory = Callable[[], ModelSpec]
"""A model's ``fmu_spec`` function: the models declare their specs, the application names which to build."""

WRAPPER_DIR = Path(__file__).resolve().parent / "c"
WRAPPER_SOURCE = "fmi2_wrapper.c"
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
COMPILER = "cc"
# -fvisibility=hidden: only the fmi2* functions are exported, so the kc_* model symbols of two FMUs
# loaded in one process cannot collide. --no-undefined: a missing symbol fails the build, not the load.
CFLAGS: tuple[str, ...] = ("-O3", "-shared", "-fPIC", "-std=c99", "-fvisibility=hidden", "-Wl,--no-undefined")
LIBS: tuple[str, ...] = ("-lm",)
PIPELINE_VERSION = "1"
"""Bumped when this module changes what it puts into an FMU."""

_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed entry dates: the same inputs give the same archive


class FMUBuildError(RuntimeError):
    """Building an FMU failed; the message names the model and says why (with the compiler's output)."""


@dataclass(frozen=True)
class BuildResult:
    """Outcome of :func:`build`: where the FMU is, whether it was compiled now, and its cache key."""

    path: Path
    compiled: bool
    key: str
    guid: str


def fmi_headers_dir() -> Path:
    """Folder of the FMI 2.0 headers shipped with fmpy (the ones the wrapper is compiled against)."""
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


@lru_cache(maxsize=4)
def compiler_version(compiler: str = COMPILER) -> str:
    """First lines of ``<compiler> --version``: part of the cache key, so a new compiler rebuilds."""
    exe = shutil.which(compiler)
    if exe is None:
        raise FMUBuildError(f"C compiler {compiler!r} not found on PATH; install gcc or clang as 'cc'")
    proc = subprocess.run([exe, "--version"], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise FMUBuildError(f"C compiler {compiler!r} --version failed: {proc.stderr.strip()}")
    return proc.stdout.strip()


def compile_shared_library(
    sources: Sequence[Path], output: Path, include_dirs: Sequence[Path] = (), *, compiler: str = COMPILER,
    cflags: Sequence[str] | None = None, extra_flags: Sequence[str] = (),
) -> None:
    """Compile C ``sources`` into the shared library ``output`` with ``cflags`` (default :data:`CFLAGS`), then
    ``extra_flags``; :class:`FMUBuildError` with cc's stderr on failure."""
    exe = shutil.which(compiler)
    if exe is None:
        raise FMUBuildError(f"C compiler {compiler!r} not found on PATH; install gcc or clang as 'cc'")
    flags = (*(CFLAGS if cflags is None else cflags), *extra_flags)
    cmd = [exe, *flags, *(f"-I{d}" for d in include_dirs), "-o", str(output), *map(str, sources), *LIBS]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise FMUBuildError(
            f"compiling {', '.join(Path(s).name for s in sources)} failed (exit {proc.returncode}).\n"
            f"command: {' '.join(cmd)}\ncompiler output:\n{proc.stderr.strip()}"
        )


def build_shared_library(name: str, sources: Sequence[Path], out_dir: Path, *,
                         extra_flags: Sequence[str] = ()) -> Path:
    """``out_dir/<name>-<key>.so`` compiled from the C ``sources`` (no FMU: a helper library such as the
    master's native loop), unless it is already there: ``key`` is a SHA-256 over the sources' names and
    contents, the compiler's identity and the flags, so a changed input gives a new file and an unchanged
    one is never recompiled. A lock serializes concurrent builds; the file appears atomically."""
    h = hashlib.sha256()
    for src in sources:
        data = Path(src).read_bytes()
        h.update(f"source/{Path(src).name}:{len(data)}:".encode())
        h.update(data)
    for label, text in (("compiler", compiler_version()), ("flags", " ".join((*CFLAGS, *extra_flags, *LIBS)))):
        h.update(f"{label}:{len(text)}:{text}".encode())
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lib = out_dir / f"{name}-{h.hexdigest()[:20]}.so"
    if lib.is_file():
        return lib
    with _lock(out_dir, name):
        if not lib.is_file():
            with tempfile.TemporaryDirectory(prefix=f"kc_build_{name}_", dir=out_dir) as tmp:
                tmp_lib = Path(tmp) / lib.name
                compile_shared_library(list(sources), tmp_lib, extra_flags=extra_flags)
                tmp_lib.replace(lib)  # same folder: atomic, a concurrent loader sees all or nothing
    return lib


def _wrapper_files() -> list[tuple[str, bytes]]:
    """The hand-written C files (wrapper and its headers) and the FMI headers, by name."""
    files = [(p.name, p.read_bytes()) for p in sorted(WRAPPER_DIR.glob("*.[ch]"))]
    if WRAPPER_SOURCE not in [name for name, _ in files]:
        raise FMUBuildError(f"the FMI wrapper {WRAPPER_DIR / WRAPPER_SOURCE} is missing")
    headers = fmi_headers_dir()
    for name in FMI_HEADERS:
        path = headers / name
        if not path.is_file():
            raise FMUBuildError(f"FMI header {path} is missing (is fmpy installed?)")
        files.append((name, path.read_bytes()))
    return files


def cache_key(
    spec: ModelSpec, generated: GeneratedSources, model_description: str, wrapper: list[tuple[str, bytes]],
    cflags: Sequence[str] | None = None,
) -> str:
    """SHA-256 (hex) over everything the FMU of ``spec`` depends on (compiled with ``cflags``, default
    :data:`CFLAGS`)."""
    h = hashlib.sha256()

    def feed(label: str, data: bytes) -> None:
        # Length-prefixed so that no two different input sets hash the same byte stream.
        h.update(f"{label}:{len(data)}:".encode())
        h.update(data)

    feed("pipeline", PIPELINE_VERSION.encode())
    feed("spec.version", spec.version.encode())
    for name, text in generated.files:
        feed(f"generated/{name}", text.encode())
    feed("modelDescription.xml", model_description.encode())
    for name, data in wrapper:
        feed(f"wrapper/{name}", data)
    feed("compiler", compiler_version().encode())
    feed("flags", " ".join((*(CFLAGS if cflags is None else cflags), *LIBS)).encode())
    for src in spec.sources:
        path = Path(src)
        if not path.is_file():
            raise FMUBuildError(f"model {spec.name!r}: source file {src} (listed in spec.sources) does not exist")
        feed(f"source/{src}", path.read_bytes())
    return h.hexdigest()


def _key_path(fmu: Path) -> Path:
    return fmu.with_name(fmu.name + ".key")


def _cached_key(fmu: Path) -> str | None:
    try:
        return json.loads(_key_path(fmu).read_text())["key"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


@contextmanager
def _lock(out_dir: Path, name: str) -> Iterator[None]:
    with open(out_dir / f".{name}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _zip_entry(zf: zipfile.ZipFile, name: str, data: bytes) -> None:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data)


def build(spec: ModelSpec, out_dir: Path, *, force: bool = False, cflags: Sequence[str] | None = None
          ) -> BuildResult:
    """Build ``out_dir/<spec.name>.fmu`` unless the cache says it is current (or ``force``).

    ``cflags``: the compiler flags (default :data:`CFLAGS`, what every shipped FMU is built with; other
    flags are for measuring them, ``benchmarks/actuator_cost.py``).

    Raises :class:`FMUBuildError` naming the model when generation, compilation or validation fails.
    """
    from fmpy.validation import validate_fmu

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = out_dir / f"{spec.name}.fmu"
    try:
        generated = generate_sources(spec)
    except Exception as exc:
        raise FMUBuildError(f"model {spec.name!r}: generating C code failed: {exc}") from exc
    wrapper = _wrapper_files()
    source_files = tuple(sorted({n for n, _ in wrapper} | {n for n, _ in generated.files}))
    c_files = tuple(n for n in source_files if n.endswith(".c"))
    description = model_description_xml(spec, generated.guid, source_files=c_files)
    key = cache_key(spec, generated, description, wrapper, cflags)

    with _lock(out_dir, spec.name):
        if not force and fmu.is_file() and _cached_key(fmu) == key:
            return BuildResult(path=fmu, compiled=False, key=key, guid=generated.guid)

        with tempfile.TemporaryDirectory(prefix=f"kc_build_{spec.name}_") as tmp:
            src_dir = Path(tmp) / "sources"
            src_dir.mkdir()
            for name, data in wrapper:
                (src_dir / name).write_bytes(data)
            for name, text in generated.files:
                (src_dir / name).write_text(text)
            lib = Path(tmp) / f"{spec.name}.so"
            try:
                compile_shared_library([src_dir / n for n in c_files], lib, [src_dir], cflags=cflags)
            except FMUBuildError as exc:
                raise FMUBuildError(f"model {spec.name!r}: {exc}") from exc

            archive = Path(tmp) / f"{spec.name}.fmu"
            with zipfile.ZipFile(archive, "w") as zf:
                _zip_entry(zf, "modelDescription.xml", description.encode())
                _zip_entry(zf, binary_entry(spec.name), lib.read_bytes())
                for name in source_files:
                    _zip_entry(zf, f"sources/{name}", (src_dir / name).read_bytes())
            problems = validate_fmu(str(archive))
            if problems:
                listing = "\n".join(f"  - {p}" for p in problems)
                raise FMUBuildError(f"model {spec.name!r}: the FMU does not validate:\n{listing}")
            write_bytes_atomic(fmu, archive.read_bytes())
        record = {"key": key, "model": spec.name, "guid": generated.guid, "compiler": compiler_version()}
        write_json_atomic(_key_path(fmu), record, indent=1)
    return BuildResult(path=fmu, compiled=True, key=key, guid=generated.guid)


def build_fmu(spec: ModelSpec, out_dir: Path, *, force: bool = False) -> Path:
    """Path of ``out_dir/<spec.name>.fmu``, built now unless the cached one is current. See :func:`build`."""
    return build(spec, out_dir, force=force).path


def load_spec(name: str, factory: SpecFactory) -> ModelSpec:
    """The :class:`ModelSpec` that ``factory`` makes for the model ``name``, checked to be one of that name."""
    try:
        spec = factory()
    except Exception as exc:
        raise FMUBuildError(f"model {name!r}: creating its spec with {factory!r} failed: {exc!r}") from exc
    if not isinstance(spec, ModelSpec):
        raise FMUBuildError(f"model {name!r}: {factory!r} returned {type(spec).__name__}, not a ModelSpec")
    if spec.name != name:
        raise FMUBuildError(f"model {name!r}: {factory!r} returned a spec named {spec.name!r}; the names must match")
    return spec


def build_all(out_dir: Path, models: Mapping[str, SpecFactory], names: Iterable[str] | None = None,
              ) -> dict[str, Path]:
    """Build (or take from cache) every model of ``models`` (name -> spec factory), or only ``names``:
    name -> FMU path."""
    selected = list(models) if names is None else list(names)
    unknown = [n for n in selected if n not in models]
    if unknown:
        raise FMUBuildError(f"unknown model {unknown[0]!r}; the models are {sorted(models)}")
    return {name: build(load_spec(name, models[name]), Path(out_dir)).path for name in selected}
