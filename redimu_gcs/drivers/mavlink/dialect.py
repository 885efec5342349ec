"""The one place that imports pymavlink, and the project's MAVLink dialect.

pymavlink picks MAVLink 1 or 2 from the process environment when it is first
imported: without MAVLINK20=1, MAVLink 2 extension fields such as
HIGHRES_IMU.id are dropped (``m.id`` then returns the message id, 105). So this
module sets it before the import, and every other module imports pymavlink
through here.

`common` (also `redimu`) is the project's dialect, drivers/mavlink/redimu.xml: pymavlink's
MAVLink 2 `common` plus PPS_EDGE. Its message classes (``common.mavlink_map[msgid]``)
define the wire layouts the tlog reader and the live driver decode. It is generated
with pymavlink's own mavgen at first use, into a per-user cache keyed by the XML's
hash and the pymavlink version ($XDG_CACHE_HOME/redimu-gcs/mavlink, else
~/.cache/redimu-gcs/mavlink, else a private folder under the temp dir), and loaded
from that file; later runs only load it.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import py_compile
import shutil
import stat
import sys
import tempfile
import threading
from importlib.metadata import version
from pathlib import Path
from types import ModuleType

os.environ["MAVLINK20"] = "1"

import pymavlink  # noqa: E402
from pymavlink import DFReader, mavutil  # noqa: E402

__all__ = ["DFReader", "DIALECT_XML", "common", "dialect_path",  # noqa: F822 (lazy, below)
           "load_dialect", "mavutil", "redimu"]

DIALECT_XML = Path(__file__).with_name("redimu.xml")
_INCLUDED = ("common.xml", "standard.xml", "minimal.xml")  # what redimu.xml pulls in
_PYMAVLINK_XML = Path(pymavlink.__file__).parent / "dialects" / "v20"
_lock = threading.Lock()
_loaded: ModuleType | None = None


def _key() -> str:
    h = hashlib.sha256(DIALECT_XML.read_bytes())
    h.update(b"\0pymavlink " + version("pymavlink").encode())
    return h.hexdigest()[:16]


def _cache_dirs() -> list[Path]:
    """Where the generated module may live, most preferred first."""
    xdg = os.environ.get("XDG_CACHE_HOME")
    try:
        base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    except RuntimeError:  # no home directory
        base = None
    uid = os.getuid() if hasattr(os, "getuid") else os.getpid()
    user = [base / "redimu-gcs" / "mavlink"] if base is not None else []
    return [*user, Path(tempfile.gettempdir()) / f"redimu-gcs-{uid}" / "mavlink"]


def _usable(folder: Path) -> bool:
    """Whether `folder` exists (creating it) and only this user can write to it.

    Code is imported from here, so a folder others can write to (a shared temp dir
    planted by someone else) is not used.
    """
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = folder.stat()
        if hasattr(os, "getuid") and st.st_uid != os.getuid():
            return False
        if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            return False
        return os.access(folder, os.W_OK)
    except OSError:
        return False


def _generate(folder: Path, target: Path) -> None:
    """Run mavgen on a copy of the XMLs in a private scratch folder, then move the
    module into place atomically, so a process racing this one never sees half a file."""
    from pymavlink.generator import mavgen

    scratch = Path(tempfile.mkdtemp(prefix=".gen-", dir=folder))
    try:
        shutil.copyfile(DIALECT_XML, scratch / DIALECT_XML.name)
        for name in _INCLUDED:
            shutil.copyfile(_PYMAVLINK_XML / name, scratch / name)
        out = scratch / "redimu.py"
        opts = mavgen.Opts(str(out), wire_protocol="2.0", language="Python3", validate=False)
        log = io.StringIO()
        with contextlib.redirect_stdout(log):
            ok = mavgen.mavgen(opts, [str(scratch / DIALECT_XML.name)])
        if not ok or not out.exists():
            raise RuntimeError(f"{DIALECT_XML}: mavgen failed: {log.getvalue().strip()[-300:]}")
        os.replace(out, target)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def dialect_path() -> Path:
    """The generated dialect module's file, generating it if no cache has it yet."""
    name = f"redimu_{_key()}.py"
    folders = [f for f in _cache_dirs() if _usable(f)]
    for folder in folders:
        if (folder / name).is_file():
            return folder / name
    for folder in folders:
        try:
            _generate(folder, folder / name)
            return folder / name
        except OSError:
            continue
    folder = Path(tempfile.mkdtemp(prefix="redimu-gcs-mavlink-"))  # private, last resort
    _generate(folder, folder / name)
    return folder / name


def _compile_once(path: Path) -> None:
    """Write the module's bytecode beside it once: compiling 1.8 MB of source costs about
    0.25 s a process, and PYTHONDONTWRITEBYTECODE would otherwise make every run pay it."""
    cached = importlib.util.cache_from_source(str(path))
    if not os.path.exists(cached):
        with contextlib.suppress(OSError, py_compile.PyCompileError):
            py_compile.compile(str(path), cfile=cached, doraise=True)


def load_dialect() -> ModuleType:
    """The project's dialect module (generated and imported once per process)."""
    global _loaded
    with _lock:
        if _loaded is None:
            path = dialect_path()
            _compile_once(path)
            module_name = "redimu_gcs_mavlink_dialect"
            spec = importlib.util.spec_from_file_location(module_name, path)
            module = importlib.util.module_from_spec(spec)
            sys.modules[module_name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[module_name]
                raise
            _loaded = module
        return _loaded


def __getattr__(name: str):
    # `common` and `redimu` load lazily, so modules that only need DFReader or
    # mavutil never run the generator.
    if name in ("common", "redimu"):
        return load_dialect()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
