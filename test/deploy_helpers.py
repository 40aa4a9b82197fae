"""Test-only helpers for the deployment tests: the real ROS 2 command line and launch system
(``<repo>/../shared/ros2-tools``, installed into the venv by its install.sh, as
``make ros2-tools`` does; absent outside this repository's CI: those tests skip), a colcon
build of the package (one per test session, shared by the modules that need it), bursts
of signals, and `Group`: a command run as a terminal's foreground job (``ros2 launch``, a
node), stopped with Ctrl-C to its process group and never left behind.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "axbycz_calib"
ROS2_TOOLS = REPO.parent / "shared" / "ros2-tools"
VENV = Path(sys.executable).parent.parent
ROS2_PREFIX = VENV / "ros2_tools_overlay"
PROCESS_TIMEOUT_S = 180.0

#: Six signals as a user and `ros2 launch` send them: Ctrl-C, Ctrl-C again, launch's
#: SIGTERM escalation, ...; `burst` sends them 2 ms apart.
BURST = (signal.SIGINT, signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGTERM, signal.SIGINT)


def burst(pid: int, signals: Sequence[int] = BURST, gap: float = 0.002, group: bool = False) -> int:
    """Send `signals` to `pid` (or its process group) `gap` s apart; how many were sent
    before it was gone."""
    sent = 0
    for sig in signals:
        try:
            if group:
                os.killpg(pid, sig)
            else:
                os.kill(pid, sig)
        except ProcessLookupError:
            break
        sent += 1
        time.sleep(gap)
    return sent


class Group:
    """`args` in a process group of its own, as a terminal runs its foreground job (Ctrl-C
    signals the whole group), its output in `log_path`. Leaving the `with` block kills the
    group if it still runs (a failed test leaves no process behind)."""

    def __init__(self, args: Sequence[str], log_path: Path, env: dict[str, str], cwd: Path) -> None:
        self.log_path = log_path
        with open(log_path, "wb") as out:
            self.p = subprocess.Popen(list(args), stdout=out, stderr=subprocess.STDOUT, env=env, cwd=cwd,
                                      start_new_session=True)

    @property
    def pid(self) -> int:
        return self.p.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait_for(self, text: str, timeout: float = 60.0) -> None:
        """Until `text` is in the output; fails (with the output's end) when the group's
        leader exits first or `timeout` s pass."""
        end = time.monotonic() + timeout
        while text not in self.log():
            assert self.p.poll() is None and time.monotonic() < end, f"no {text!r}:\n{self.log()[-3000:]}"
            time.sleep(0.02)

    def ctrl_c(self, presses: int = 1, gap: float = 0.05, signals: Sequence[int] = ()) -> int:
        """SIGINT to the group `presses` times (or `signals`), `gap` s apart: how many were sent."""
        return burst(self.pid, list(signals) or [signal.SIGINT] * presses, gap=gap, group=True)

    def wait(self, timeout: float = 30.0) -> int:
        return self.p.wait(timeout)

    def __enter__(self) -> Group:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.p.poll() is None:
            os.killpg(self.pid, signal.SIGKILL)
            self.p.wait(10)


def ros2_env(base: dict[str, str], tmp: Path) -> dict[str, str]:
    """`base` with the ros2-tools overlay's env.sh applied (installed first when needed:
    idempotent, under 1 s when already there); skips the test where the folder is absent."""
    if not (ROS2_TOOLS / "install.sh").is_file():
        pytest.skip(f"the ROS 2 command line is not here ({ROS2_TOOLS} absent): ros2 launch tests skipped")
    if not (ROS2_PREFIX / "env.sh").is_file():
        r = subprocess.run(["bash", str(ROS2_TOOLS / "install.sh"), str(VENV), str(ROS2_PREFIX)],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"ros2-tools install.sh failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    r = subprocess.run(["bash", "-c", f'. "{ROS2_PREFIX}/env.sh" >/dev/null && env -0'],
                       capture_output=True, env=base, timeout=60)
    assert r.returncode == 0, r.stderr.decode(errors="replace")
    env = dict(item.split("=", 1) for item in r.stdout.decode().split("\0") if "=" in item)
    env["ROS_LOG_DIR"] = str(tmp / "roslog")
    env["TMPDIR"] = str(tmp)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def colcon_build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The install base of a colcon build of a copy of the package (built once per session)."""
    ws = tmp_path_factory.getbasetemp() / "colcon_ws"
    done = ws / "install" / ".axbycz_built"
    if done.exists():
        return ws / "install"
    if ws.exists():
        shutil.rmtree(ws)
    pkg = ws / "src" / PACKAGE
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "*.pyc")
    pkg.mkdir(parents=True)
    for name in ("setup.py", "setup.cfg", "package.xml"):
        shutil.copy2(REPO / name, pkg / name)
    for name in ("resource", "config", "launch", "rviz", PACKAGE):
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, pkg / name, ignore=ignore)
    exe = Path(sys.executable).parent / "colcon"
    colcon = str(exe) if exe.exists() else shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon not found next to the test's Python nor on PATH (make venv installs it)")
    cmd = [colcon, "--log-base", str(ws / "log"), "build", "--base-paths", str(ws / "src"),
           "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
           "--event-handlers", "console_direct-"]
    proc = subprocess.run(cmd, cwd=ws, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S,
                          env=dict(os.environ))
    assert proc.returncode == 0, (
        f"colcon build failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    done.touch()
    return ws / "install"


def with_install(env: dict[str, str], install: Path) -> dict[str, str]:
    """`env` finding the colcon-installed package (ament index, console scripts, modules)
    first, as sourcing its install/setup.bash does."""
    prefix = install / PACKAGE
    site = next((prefix / "lib").glob("python3*/site-packages"))
    out = dict(env)
    out["AMENT_PREFIX_PATH"] = os.pathsep.join(p for p in (str(prefix), env.get("AMENT_PREFIX_PATH", "")) if p)
    out["PYTHONPATH"] = os.pathsep.join(p for p in (str(site), env.get("PYTHONPATH", "")) if p)
    return out


def ros2(env: dict[str, str]) -> str:
    """The `ros2` executable of the ros2-tools install."""
    exe = shutil.which("ros2", path=env.get("PATH"))
    assert exe, "ros2 not on the PATH of ros2-tools' env.sh"
    return exe
