"""The sandbox every worker runs in: the kernel's namespaces, through ``bubblewrap``.

``bwrap`` (Debian package ``bubblewrap``) starts the worker with its own PID, network,
IPC and UTS namespaces and a mount namespace that shows only what Python needs, read-only:
the system's ``/usr`` and libraries, the interpreter, its virtual environment and the
student build of the package. The working folder is a size-limited tmpfs. The grader, its
output folder, the other submissions and the secret are not in it at all. When the grader
runs as root, the worker drops to a user of its own (one per ``--jobs`` slot, no
capabilities), so that a process limit applies and nothing it could reach is writable.
"""

from __future__ import annotations

import functools
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

MODES = ("auto", "required", "off")
INSTALL = "install the Debian package `bubblewrap` (apt-get install bubblewrap)"
FIRST_UID = 61000  # the sandbox users: a block of 64 per grading run, one per --jobs slot


@dataclass(frozen=True)
class Sandbox:
    """How workers are isolated in one grading run.

    Attributes:
        bwrap: the ``bwrap`` executable, or ``""`` for no sandbox (today's isolation:
            a process of the grader's user, its own process group, rlimits).
        scratch_mb: the size of the tmpfs that is the worker's working folder.
        max_processes: the most processes (threads included) a submission may run, when
            the grader is root and can give it a user of its own.
        missing: why there is no sandbox under ``--sandbox auto`` (empty otherwise).
    """

    bwrap: str = ""
    scratch_mb: int = 256
    max_processes: int = 256
    missing: str = ""

    @property
    def enabled(self) -> bool:
        return bool(self.bwrap)

    @property
    def own_user(self) -> bool:
        """Whether each worker runs as a user of its own (the grader is root)."""
        return self.enabled and os.geteuid() == 0 and shutil.which("setpriv") is not None

    def describe(self) -> str:
        if not self.enabled:
            why = f" ({self.missing}; {INSTALL})" if self.missing else " (--sandbox off)"
            return f"no sandbox{why}: submissions run with the grader's user rights (see the README's threat model)"
        who = (
            "a user of its own, no capabilities" if self.own_user else "the grader's user in a user namespace"
        )
        return (
            f"sandbox on (bubblewrap): no network, own PID namespace, read-only system, "
            f"{self.scratch_mb} MB scratch, as {who}"
        )

    def command(self, argv: list[str], build: Path, slot: int) -> list[str]:
        """``argv`` (a Python command line) wrapped to run in the sandbox."""
        if not self.enabled:
            return argv
        ro = {"/usr", "/lib", "/lib64", "/bin", "/sbin", "/etc/alternatives", "/etc/ld.so.cache"}
        ro |= {sys.base_prefix, sys.prefix, str(build)}
        ro.add(os.path.dirname(os.path.realpath(sys.executable)))
        ro.add(os.path.dirname(os.path.dirname(os.path.realpath(sys.executable))))
        cmd = [self.bwrap, "--unshare-pid", "--unshare-net", "--unshare-ipc", "--unshare-uts"]
        cmd += ["--unshare-cgroup-try", "--die-with-parent", "--new-session"]
        if not self.own_user:
            cmd += ["--unshare-user"]
        made: set[str] = set()
        for path in sorted(p for p in ro if os.path.exists(p)):
            for parent in reversed(Path(path).parents):
                if str(parent) != "/" and str(parent) not in made:
                    made.add(str(parent))
                    cmd += ["--perms", "0755", "--dir", str(parent)]  # traversable by the sandbox user
            cmd += ["--ro-bind", path, path]
        cmd += ["--proc", "/proc", "--dev", "/dev"]
        cmd += ["--size", str(self.scratch_mb * 2**20), "--perms", "01777", "--tmpfs", "/scratch"]
        cmd += ["--chdir", "/scratch", "--setenv", "HOME", "/scratch", "--setenv", "TMPDIR", "/scratch"]
        if self.own_user:
            # Per run and slot, so that a fork bomb that uses up one user's process limit
            # does not stop another worker, of this run or of another one on the machine.
            uid = str(FIRST_UID + (os.getpid() % 4096) * 64 + slot % 64)
            cmd += ["--", "/usr/bin/setpriv", "--reuid", uid, "--regid", uid, "--clear-groups"]
            cmd += ["--inh-caps=-all", "--bounding-set=-all", "--no-new-privs"]
        else:
            cmd += ["--"]
        return cmd + argv


def choose(mode: str, scratch_mb: int = 256) -> Sandbox:
    """The sandbox for ``mode`` (``auto``, ``required`` or ``off``) on this machine.

    Raises:
        RuntimeError: for ``required`` where the sandbox cannot run; says what to install.
    """
    if mode not in MODES:
        raise ValueError(f"--sandbox must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "off":
        return Sandbox(scratch_mb=scratch_mb)
    problem = unavailable()
    if problem:
        if mode == "required":
            raise RuntimeError(f"--sandbox required, but the sandbox cannot run here: {problem}; {INSTALL}")
        return Sandbox(scratch_mb=scratch_mb, missing=problem)
    return Sandbox(bwrap=shutil.which("bwrap") or "", scratch_mb=scratch_mb)


def unavailable() -> str:
    """Why the sandbox cannot run on this machine, or ``""`` when it can (tried for real)."""
    bwrap = shutil.which("bwrap")
    if not bwrap or not sys.platform.startswith("linux"):
        return "bubblewrap (bwrap) is not installed"
    return _probe(bwrap, os.geteuid())


@functools.cache
def _probe(bwrap: str, euid: int) -> str:
    """Start a sandboxed interpreter once per process (a grading run's first line)."""
    import subprocess

    del euid  # part of the cache key: the sandbox differs for root
    probe = Sandbox(bwrap=bwrap).command([sys.executable, "-I", "-c", "pass"], Path(sys.prefix), 0)
    try:
        done = subprocess.run(probe, capture_output=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"bwrap could not start ({exc})"
    if done.returncode != 0:
        return f"bwrap could not create the namespaces ({done.stderr.decode(errors='replace').strip()[:200]})"
    return ""
