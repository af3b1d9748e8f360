"""Which code and environment produced a result.

Every row of ``runs.parquet`` carries ``tunebench_version`` and
``code_fingerprint``, stamped by the process that computed the case. The
fingerprint is ``git describe --always --dirty`` of the checkout when the
package is one (a ``.git`` next to ``bench/``), otherwise ``src-`` and the
first 12 hex digits of the SHA-256 of the package sources (``bench``,
``tuners``, ``plants``: Python files and package data); either way followed by
the installed third-party plugin distributions (``name==version`` and a hash of
the top-level packages their entry points name, so an edit there without a new version counts). It is
computed once per process. The Parquet tables carry the environment (Python,
platform, package versions) in their schema metadata under ``tunebench``.

A run folder's marker lists the fingerprints of the code that computed its
cases; resuming or extending with another one is refused unless allowed.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import platform
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, entry_points, version
from pathlib import Path

from bench.model.errors import UsageError

PACKAGES = ("numpy", "scipy", "control", "numba", "llvmlite", "pyswarms", "optuna", "cmaes", "pandas", "pyarrow",
            "joblib", "matplotlib", "scikit-posthocs", "pydantic")  # fmt: skip
SOURCE_PACKAGES = ("bench", "tuners", "plants")
SOURCE_SUFFIXES = (".py", ".toml", ".yaml")
PARQUET_KEY = b"tunebench"
ROW_COLUMNS = ("tunebench_version", "code_fingerprint")


def tunebench_version() -> str:
    from bench import __version__

    return __version__


def project_root() -> Path:
    """The folder holding the ``bench``, ``tuners`` and ``plants`` packages."""
    return Path(__file__).resolve().parents[2]  # bench/experiment/provenance.py


def git_describe(root: Path) -> str | None:
    """``git describe --always --dirty`` of ``root`` when it is a git checkout, else None."""
    if not (root / ".git").exists():
        return None
    env = os.environ | {"GIT_OPTIONAL_LOCKS": "0"}  # concurrent workers: no index refresh written back, no lock taken
    try:
        done = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"], capture_output=True,
                              text=True, timeout=30, env=env, check=False)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    text = done.stdout.strip()
    return text if done.returncode == 0 and text else None


def source_hash(root: Path) -> str:
    """SHA-256 (12 hex digits) of the package sources under ``root``: relative paths and contents."""
    digest = hashlib.sha256()
    for package in SOURCE_PACKAGES:
        files = sorted(p for p in (root / package).rglob("*") if p.suffix in SOURCE_SUFFIXES and "__pycache__" not in p.parts)
        for path in files:
            digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def module_sources(top: str) -> list[tuple[str, Path]]:
    """``(name, path)`` of each source file of the top-level module or package ``top`` (its name relative to the
    folder holding ``top``), found without importing it; [] if there is none."""
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return []
    if spec is None:
        return []
    if spec.submodule_search_locations:
        return sorted((p.relative_to(Path(folder).parent).as_posix(), p) for folder in spec.submodule_search_locations
                      for p in Path(folder).rglob("*")
                      if p.suffix in SOURCE_SUFFIXES and "__pycache__" not in p.parts and p.is_file())  # fmt: skip
    origin = Path(spec.origin) if spec.origin else None
    return [(origin.name, origin)] if origin is not None and origin.is_file() else []


def plugin_distributions() -> list[str]:
    """``name==version src-HASH`` of each installed distribution, besides tunebench, that registers a plant or tuner.

    The hash (12 hex digits of SHA-256) covers the sources of the top-level module or package of each of its entry
    points (``my_pkg`` for ``my_pkg.tuners:T``), so a plugin edited there without a new version (an editable
    install) changes the fingerprint too; a module of the distribution outside those is not covered.
    """
    from bench.model.registry import BUILTIN, GROUPS

    modules: dict[str, set[str]] = {}
    for group in GROUPS.values():
        for ep in entry_points(group=group):
            dist = getattr(ep, "dist", None)
            if dist is not None and dist.metadata["Name"] != BUILTIN:
                top = ep.value.split(":")[0].strip().split(".")[0]
                modules.setdefault(f"{dist.metadata['Name']}=={dist.version}", set()).add(top)
    found = []
    for name, tops in sorted(modules.items()):
        digest = hashlib.sha256()
        for top in sorted(tops):
            for name_in_folder, path in module_sources(top):
                try:
                    content = path.read_bytes()
                except OSError:  # unreadable: the name alone counts, and the run goes on
                    content = b"\0unreadable"
                digest.update(name_in_folder.encode() + b"\0" + content + b"\0")
        found.append(f"{name} src-{digest.hexdigest()[:12]}")
    return found


@functools.cache
def code_fingerprint() -> str:
    """The fingerprint of the code in this process (computed once; see the module docstring)."""
    root = project_root()
    code = git_describe(root) or f"src-{source_hash(root)}"
    plugins = plugin_distributions()
    return f"{code} ({', '.join(plugins)})" if plugins else code


def row_stamp() -> dict[str, str]:
    """The provenance columns of a case row."""
    return {"tunebench_version": tunebench_version(), "code_fingerprint": code_fingerprint()}


def check_code(stored: list[str], out: Path, allow_code_change: bool) -> list[str]:
    """The fingerprints a resumed run folder will list; a UsageError when the code changed and that is not allowed."""
    current = code_fingerprint()
    if current in stored:
        return stored
    if not allow_code_change:
        was = f"it was {stored[-1]}" if stored else "the folder does not record which code computed its cases"
        raise UsageError(f"--resume {out}: the code changed since the run started ({was}, now {current}); "
                         "add --allow-code-change to go on with this code (the report then names both)")  # fmt: skip
    return [*stored, current]


def environment() -> dict[str, str]:
    """Python, platform, CPU and the versions of the numerical packages."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {"python": sys.version.split()[0], "platform": platform.platform(), "CPU": cpu, "cores": str(os.cpu_count())}
    for name in PACKAGES:
        try:
            info[name] = version(name)
        except PackageNotFoundError:
            info[name] = "not installed"
    return info


def to_parquet(frame, path: Path) -> Path:
    """Write ``frame`` (without its index) to ``path`` atomically, with the provenance in the schema metadata."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from bench.model import atomic

    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = {"tunebench_version": tunebench_version(), "code_fingerprint": code_fingerprint(), "environment": environment()}
    table = table.replace_schema_metadata({**(table.schema.metadata or {}), PARQUET_KEY: json.dumps(meta).encode()})
    return atomic.replace(path, lambda fh: pq.write_table(table, fh))


def parquet_provenance(path: Path) -> dict:
    """The provenance a table written by :func:`to_parquet` carries ({} for one without)."""
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata or {}
    return json.loads(meta[PARQUET_KEY]) if PARQUET_KEY in meta else {}
