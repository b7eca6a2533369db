"""Output files and folders the tools write: one rule for every writer.

1. An output path names a regular file, a folder, or nothing. Anything else (a FIFO, a device
   such as /dev/null, a socket) is refused: writing would block, or replace a system file.
2. A symbolic link is followed: the file or folder it names is written, under the same rules,
   and the link stays a link (a dangling link names the file to create).
3. An output is never one of the run's inputs (compared after following links).
4. A file is written under a hidden temporary name beside its real path and renamed into place
   only when complete; the temporary is removed when the run fails or is stopped by a signal
   (`signals_raise`), so no partial output is left behind.
5. A folder is written only when it is absent, empty, or was written by an `atr` tool before
   (it holds that tool's manifest, MANIFEST). Only the files of the manifest are replaced;
   nothing else in the folder is touched. A folder holding anything else is refused unless
   `force`, and then too only the files the tool writes are replaced.

Stdlib only, importable from every layer (the simulator, the bag tools, the baselines, the
command-line tools).
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import stat
import tempfile
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager

#: the file in an output folder listing the files the tool wrote there (relative paths)
MANIFEST = ".atr-output.json"

_KINDS = ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def real_path(path: str | os.PathLike) -> str:
    """`path` absolute, every symbolic link followed (also a dangling one: the file it names)."""
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def _kind(mode: int) -> str | None:
    for test, name in _KINDS:
        if test(mode):
            return name
    return None


def _same(a: str, b: str | os.PathLike) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return real_path(a) == real_path(b)


def _inputs(inputs: Iterable) -> list[str]:
    return [os.fspath(i) for i in inputs if i]


def output_file(path: str | os.PathLike, inputs: Iterable = (), what: str = "") -> str:
    """Check `path` as an output file (the rules above) and return the real path to write.
    ValueError naming `path` (a `what`, e.g. 'bag') and the problem."""
    given = os.fspath(path)
    write = f"cannot write {what}".rstrip()
    real = real_path(given)
    via = f" (a link to {real})" if real != os.path.abspath(given) else ""
    parent = os.path.dirname(real)
    if not os.path.isdir(parent):
        raise ValueError(f"{given}: {write}{via}: folder {parent} does not exist")
    try:
        st = os.stat(real)
    except FileNotFoundError:
        st = None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise ValueError(f"{given}: {write}{via}: it is a folder")
        kind = _kind(st.st_mode)
        if kind is not None or not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{given}{via}: is {kind or 'not a regular file'}; an output must be a regular "
                             "file or absent, so it is left alone")
    for i in _inputs(inputs):
        if os.path.exists(i) and _same(real, i):
            raise ValueError(f"{given}: the output must not be an input ({i})")
    return real


def temp_beside(real: str) -> str:
    """A hidden temporary file name in the folder of `real` (the same file system, so it is
    renamed into place when complete): `.NAME.PID.RANDOM.tmp`, for the caller to create with
    mode 'x' (the umask's permissions, as the output would get)."""
    folder, name = os.path.split(real)
    return os.path.join(folder, f".{name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


@contextmanager
def atomic_file(path: str | os.PathLike, inputs: Iterable = (), mode: str = "w") -> Iterator:
    """An open temporary file that becomes `path` (its real path) when the block ends normally;
    removed when it raises. The output is checked first (`output_file`)."""
    real = output_file(path, inputs)
    tmp = temp_beside(real)
    try:
        with open(tmp, mode.replace("w", "x")) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, real)
        tmp = None
    finally:
        if tmp is not None:
            _remove(tmp)


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


# --- folders -------------------------------------------------------------------------------------

def _manifest(folder: str) -> list[str] | None:
    """The files an atr tool wrote into `folder` (None: no manifest, or an unreadable one)."""
    try:
        with open(os.path.join(folder, MANIFEST)) as f:
            files = json.load(f).get("files")
    except (OSError, ValueError, AttributeError):
        return None
    if not isinstance(files, list) or not all(isinstance(x, str) for x in files):
        return None
    return [x for x in files if _inside(folder, x)]


def _inside(folder: str, rel: str) -> bool:
    full = os.path.normpath(os.path.join(folder, rel))
    return not os.path.isabs(rel) and full.startswith(folder.rstrip(os.sep) + os.sep)


def _files_below(folder: str) -> list[str]:
    out = []
    for root, _, files in os.walk(folder):
        for name in files:
            out.append(os.path.relpath(os.path.join(root, name), folder))
    return sorted(x for x in out if x != MANIFEST)


def check_output_dir(target: str | os.PathLike, inputs: Iterable = (), force: bool = False,
                     make_parents: bool = False) -> str:
    """Check `target` as an output folder (the rules above) before the work starts, and return
    its real path (`make_parents`: a missing parent folder will be made). ValueError naming
    `target` and the problem."""
    given = os.fspath(target)
    real = real_path(given)
    via = f" (a link to {real})" if real != os.path.abspath(given) else ""
    if not make_parents and not os.path.isdir(os.path.dirname(real)):
        raise ValueError(f"{given}: cannot write{via}: folder {os.path.dirname(real)} does not exist")
    for i in _inputs(inputs):
        if os.path.exists(i) and _same(real, i):
            raise ValueError(f"{given}: the output must not be an input ({i})")
    if not os.path.lexists(real):
        return real
    if not os.path.isdir(real):
        kind = _kind(os.stat(real).st_mode) if os.path.exists(real) else None
        raise ValueError(f"{given}{via}: exists and is {kind or 'a file'}, not a folder")
    entries = os.listdir(real)
    if entries and _manifest(real) is None and not force:
        shown = ", ".join(sorted(entries)[:3]) + (", ..." if len(entries) > 3 else "")
        raise ValueError(f"{given}{via}: holds files this tool did not write ({shown}); give a new or empty "
                         "folder, or --force to replace only the files this tool writes")
    return real


def publish_dir(tmp: str, target: str | os.PathLike, force: bool = False, inputs: Iterable = (),
                tool: str = "atr") -> str:
    """Move a finished output folder `tmp` into place at `target` (the rules above) and return
    the real path. An absent or empty target becomes `tmp` at once; otherwise each file of
    `tmp` replaces its namesake, files of the previous manifest that this run did not write are
    removed, and nothing else is touched. `tmp` is gone afterwards, whatever happens."""
    try:
        real = check_output_dir(target, inputs, force)
        files = _files_below(tmp)
        for i in _inputs(inputs):
            for rel in files:
                if os.path.exists(i) and os.path.exists(os.path.join(real, rel)) and _same(os.path.join(real, rel), i):
                    raise ValueError(f"{target}: the output must not be an input ({i}): it would be replaced")
        with open(os.path.join(tmp, MANIFEST), "w") as f:
            json.dump({"tool": tool, "files": files}, f, indent=1)
        if not os.path.lexists(real) or (os.path.isdir(real) and not os.listdir(real)):
            if os.path.isdir(real):
                os.rmdir(real)
            os.rename(tmp, real)
            return real
        previous = set(_manifest(real) or ())
        for rel in files:
            dest = os.path.join(real, rel)
            if os.path.isdir(dest) and not os.path.islink(dest):
                raise ValueError(f"{target}: {rel} is a folder there; it is left alone, so the output cannot be written")
            os.makedirs(os.path.dirname(dest), exist_ok=True)
            os.replace(os.path.join(tmp, rel), dest)
        for rel in sorted(previous - set(files)):
            _remove(os.path.join(real, rel))
            _prune_empty(real, os.path.dirname(rel))
        os.replace(os.path.join(tmp, MANIFEST), os.path.join(real, MANIFEST))
        return real
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _prune_empty(root: str, rel_dir: str) -> None:
    while rel_dir:
        try:
            os.rmdir(os.path.join(root, rel_dir))
        except OSError:
            return
        rel_dir = os.path.dirname(rel_dir)


@contextmanager
def output_dir(target: str | os.PathLike, inputs: Iterable = (), force: bool = False,
               tool: str = "atr", make_parents: bool = False) -> Iterator[str]:
    """A temporary folder beside `target` to write into; published at `target` when the block
    ends normally (`publish_dir`), removed when it raises. The target is checked first
    (`make_parents`: a missing parent folder is made)."""
    real = check_output_dir(target, inputs, force, make_parents)
    if make_parents:
        os.makedirs(os.path.dirname(real), exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(real)}.", suffix=".tmp", dir=os.path.dirname(real))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    publish_dir(tmp, target, force=force, inputs=inputs, tool=tool)


# --- signals -------------------------------------------------------------------------------------

class Stopped(BaseException):
    """Raised in the main thread by a signal that would otherwise end the process without
    cleaning up (see `signals_raise`); `signum` is the signal."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"stopped by {signal.Signals(signum).name}")

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


#: the signals whose default action ends the process and that a process can catch
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGHUP", "SIGINT", "SIGQUIT", "SIGTERM", "SIGUSR1", "SIGUSR2",
                                                 "SIGALRM", "SIGVTALRM", "SIGPROF", "SIGXCPU", "SIGXFSZ")
                     if hasattr(signal, n))


class StopFlag:
    """A stop request that a signal handler sets and the main thread waits on. threading.Event
    cannot be both: a handler runs on the main thread between bytecodes, and a signal landing
    while that thread is inside Event.wait (which holds the event's lock between its timed waits)
    makes the handler's set() wait for a lock its own thread holds: the process hangs, deaf to
    every later signal. Here set() only stores a bool and wait() sleeps in short steps."""

    #: longest sleep between two looks at the flag, seconds
    POLL_S = 0.01

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until the flag is set or `timeout` seconds have passed; the flag."""
        end = None if timeout is None else time.monotonic() + timeout
        while not self._set:
            step = self.POLL_S if end is None else min(self.POLL_S, end - time.monotonic())
            if step <= 0:
                break
            time.sleep(step)
        return self._set


#: The signal that fired in the running `signals_raise` block (empty: none, or no block).
_FIRED: list[int] = []


@contextmanager
def signals_raise() -> Iterator[None]:
    """While the block runs, each catchable signal that would end the process raises `Stopped`
    in the main thread, so `with` blocks and `finally` clauses remove temporary outputs. Only
    the first signal raises (a second one during the clean-up is ignored); the previous
    handlers come back afterwards. Outside the main thread this does nothing."""
    import threading
    global _FIRED
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []

    def handler(signum, frame):
        if not fired:
            fired.append(signum)
            raise Stopped(signum)

    old, outer = {}, _FIRED
    _FIRED = fired
    try:
        for sig in STOP_SIGNALS:
            old[sig] = signal.signal(sig, handler)
        yield
    finally:
        _FIRED = outer
        for sig, h in old.items():
            signal.signal(sig, h)


def raise_if_stopped() -> None:
    """Raise `Stopped` again if a stop signal fired in the running `signals_raise` block. A
    signal that lands while C code calls back into Python (rclpy's deserialize_message building
    a message) raises there, and the extension reports it as an error of its own: code that
    turns such errors into its own messages calls this first, so the stop is not lost."""
    if _FIRED:
        raise Stopped(_FIRED[0])
