"""``python -m cbfgen.cli ARGS`` as a real process, without paying for the interpreter's start-up.

Most command-line tests check what one ``cbfgen`` command prints and exits with; several hundred
of them run, and each fresh interpreter spends 1.3–2.8 s of CPU importing SymPy, SciPy and
cbfgen before the command even parses its options (more than half of the suite's CPU on a
2-core machine). :func:`run_cbfgen` starts, once per test process and per start-up environment,
a *zygote*: an interpreter that has imported cbfgen's command line and its heavy dependencies
and does nothing else (no threads). For each command it forks a child, which takes the
command's working directory, environment, stdin, stdout and stderr (files), runs the module
``cbfgen.cli`` as ``__main__`` exactly as ``python -m cbfgen.cli`` does, shuts down as the
interpreter would (non-daemon threads joined, ``atexit`` handlers run, streams flushed) and
exits with the command's status. So every command still runs in a process of its own, with
its own cwd, fds and exit code; what it does not get is a fresh import of modules that importing
has no side effect on.

Start-up settings that only a fresh interpreter reads (``PYTHONHASHSEED``, ``PYTHONPATH``,
``PYTHONWARNINGS``, every ``PYTHON*`` variable) select the zygote: one per distinct set. Tests
that are about the interpreter itself (hash seeds, import structure, a killed process) start
their own processes as before. ``CBFGEN_TEST_FRESH_PROCESSES=1`` makes :func:`run_cbfgen` start a
fresh interpreter for every command (the slow, original way), to rule the zygote out.
"""
from __future__ import annotations

import json
import locale
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

#: What the zygote imports before it forks: the command line and what its commands import.
PRELOAD = ("cbfgen", "cbfgen.cli.app", "cbfgen.cli.reproduce", "cbfgen.cli.traffic", "cbfgen.cli.compare",
           "cbfgen.build", "cbfgen.derive", "cbfgen.codegen", "cbfgen.sim", "cbfgen.studies.executor",
           "cbfgen.output.plots")

_ZYGOTE = r'''
import atexit, importlib, io, json, os, runpy, signal, sys, threading, traceback
requests_fd, replies_fd = int(sys.argv[1]), int(sys.argv[2])
for name in json.loads(sys.argv[3]):
    try:
        importlib.import_module(name)
    except ImportError:
        pass
signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the kernel reaps the children: no zombies
requests, replies = os.fdopen(requests_fd, "r"), os.fdopen(replies_fd, "w")


def child(req):
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)  # the command waits for its own children
    os.close(requests_fd)
    os.close(replies_fd)
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    for fd, path, flags in ((0, req["stdin"], os.O_RDONLY), (1, req["stdout"], os.O_WRONLY | os.O_CREAT),
                            (2, req["stderr"], os.O_WRONLY | os.O_CREAT)):
        opened = os.open(path, flags, 0o644)
        os.dup2(opened, fd)
        os.close(opened)
    sys.path[0] = os.getcwd()  # as `python -m` puts the working directory first
    code = 0
    try:
        sys.argv = ["-m", *req["args"]]
        runpy.run_module("cbfgen.cli", run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        if exc.code is None:
            code = 0
        elif isinstance(exc.code, int):
            code = exc.code & 0xFF
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:
        traceback.print_exc()
        code = 1
    # the interpreter's shutdown: non-daemon threads, atexit, the streams
    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    with open(req["rc"] + ".tmp", "w") as f:
        f.write(str(code))
    os.replace(req["rc"] + ".tmp", req["rc"])
    os._exit(code)


for line in requests:
    req = json.loads(line)
    pid = os.fork()
    if pid == 0:
        try:
            child(req)
        finally:
            os._exit(70)
    replies.write(f"{pid}\n")
    replies.flush()
'''


def _startup_key(env: dict[str, str]) -> tuple:
    return tuple(sorted((k, v) for k, v in env.items() if k.startswith("PYTHON")))


class _Zygote:
    def __init__(self, env: dict[str, str]):
        requests_r, self._requests_w = os.pipe()
        self._replies_r, replies_w = os.pipe()
        self.log = tempfile.NamedTemporaryFile(prefix="cbfgen-zygote-", suffix=".log", delete=False)
        self.proc = subprocess.Popen([sys.executable, "-c", _ZYGOTE, str(requests_r), str(replies_w),
                                      json.dumps(PRELOAD)], pass_fds=(requests_r, replies_w), env=env,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self.log)
        os.close(requests_r)
        os.close(replies_w)
        self.requests = os.fdopen(self._requests_w, "w")
        self.replies = os.fdopen(self._replies_r, "r")
        self.lock = threading.Lock()

    def fork(self, request: dict) -> int:
        with self.lock:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the CLI zygote exited ({self.proc.returncode}); see {self.log.name}")
            self.requests.write(json.dumps(request) + "\n")
            self.requests.flush()
            line = self.replies.readline()
        if not line:
            raise RuntimeError(f"the CLI zygote did not answer; see {self.log.name}")
        return int(line)

    def close(self) -> None:
        self.requests.close()
        self.proc.wait(timeout=30)
        self.replies.close()
        os.unlink(self.log.name)


_zygotes: dict[tuple, _Zygote] = {}
_zygotes_lock = threading.Lock()


def _zygote(env: dict[str, str]) -> _Zygote:
    key = _startup_key(env)
    with _zygotes_lock:
        if key not in _zygotes:
            _zygotes[key] = _Zygote(env)
        return _zygotes[key]


def close_zygotes() -> None:
    """Stop every zygote of this process (the session's end)."""
    with _zygotes_lock:
        for zygote in _zygotes.values():
            zygote.close()
        _zygotes.clear()


def _text(data: bytes) -> str:
    """As ``subprocess.run(text=True)`` decodes: the locale's encoding, universal newlines."""
    return data.decode(locale.getpreferredencoding(False)).replace("\r\n", "\n").replace("\r", "\n")


def run_cbfgen(args, cwd, env: dict[str, str] | None = None, input: str | None = None,
               timeout: float | None = None) -> subprocess.CompletedProcess:
    """``subprocess.run([sys.executable, "-m", "cbfgen.cli", *args], cwd=cwd, env=env, input=input,
    capture_output=True, text=True, timeout=timeout)``, by a fork of the zygote (see the module)."""
    args = [str(a) for a in args]
    env = dict(os.environ if env is None else env)
    command = [sys.executable, "-m", "cbfgen.cli", *args]
    if os.environ.get("CBFGEN_TEST_FRESH_PROCESSES"):
        return subprocess.run(command, cwd=cwd, env=env, input=input, capture_output=True, text=True,
                              timeout=timeout)
    folder = tempfile.mkdtemp(prefix="cbfgen-cli-")
    try:
        paths = {k: os.path.join(folder, k) for k in ("stdin", "stdout", "stderr", "rc")}
        with open(paths["stdin"], "w") as f:
            f.write(input or "")
        pid = _zygote(env).fork({"args": args, "cwd": str(cwd), "env": env, **paths})
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.001
        while not os.path.exists(paths["rc"]):
            if not _alive(pid):  # ended without its status: killed, or crashed
                if os.path.exists(paths["rc"]):
                    break
                returncode = -signal.SIGKILL
                return subprocess.CompletedProcess(command, returncode, *_outputs(paths))
            if deadline is not None and time.monotonic() > deadline:
                _kill(pid)
                raise subprocess.TimeoutExpired(command, timeout, *(o.encode() for o in _outputs(paths)))
            time.sleep(delay)
            delay = min(2 * delay, 0.01)
        with open(paths["rc"]) as f:
            returncode = int(f.read())
        while _alive(pid):  # its last moments: os._exit after the status file
            time.sleep(0.001)
        return subprocess.CompletedProcess(command, returncode, *_outputs(paths))
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _outputs(paths: dict[str, str]) -> tuple[str, str]:
    out = []
    for name in ("stdout", "stderr"):
        try:
            with open(paths[name], "rb") as f:
                out.append(_text(f.read()))
        except FileNotFoundError:
            out.append("")
    return out[0], out[1]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
