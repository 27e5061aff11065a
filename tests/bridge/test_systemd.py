"""The hardened unit in data/systemd: systemd's own checks, and the sandbox it implies."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "data" / "systemd" / "auv-servo.service"
SHIPPED_BINARY = "/usr/bin/auv-servo"
ANALYZE = shutil.which("systemd-analyze")

needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed")


def _settings() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if line and not line.startswith(("#", "[")):
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


def test_unit_has_the_settings_the_service_relies_on() -> None:
    s = _settings()
    assert s["Type"] == ["notify"]
    assert s["NotifyAccess"] == ["main"]
    assert s["Restart"] == ["on-failure"]
    assert s["ExecStart"] == [f"{SHIPPED_BINARY} serve --config /etc/auv-servo/config.toml"]
    assert s["StateDirectory"] == ["auv-servo"]
    assert s["MemoryDenyWriteExecute"] == ["yes"]
    assert s["CapabilityBoundingSet"] == [""]
    assert "AF_UNIX" in s["RestrictAddressFamilies"][0].split()
    # The service loop pets the watchdog at half of WatchdogSec; the unit must ask for one.
    assert re.fullmatch(r"\d+s", s["WatchdogSec"][0])


def _verify(unit: Path) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run(
        [ANALYZE, "verify", "--man=no", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


@needs_analyze
def test_verify_passes_once_the_binary_exists(tmp_path: Path) -> None:
    # verify checks that ExecStart's binary is executable. Point a copy at the console script of
    # this environment (a real executable), changing nothing else, and it must pass cleanly.
    script = Path(sys.executable).with_name("auv-servo")
    if not script.is_file():
        pytest.skip(f"{script} is not installed (pip install -e .)")
    text = UNIT.read_text()
    assert text.count(SHIPPED_BINARY) == 2  # ExecStart and the comment that explains it
    copy = tmp_path / "auv-servo.service"
    copy.write_text(text.replace(f"ExecStart={SHIPPED_BINARY}", f"ExecStart={script}"))
    result = _verify(copy)
    assert result.returncode == 0, result.stderr
    assert result.stderr.strip() == ""


@needs_analyze
def test_verify_on_the_shipped_unit_only_misses_the_binary() -> None:
    result = _verify(UNIT)
    if Path(SHIPPED_BINARY).exists():
        assert result.returncode == 0, result.stderr
        return
    complaints = [line for line in result.stderr.splitlines() if line.strip()]
    assert complaints == [
        f"auv-servo.service: Command {SHIPPED_BINARY} is not executable: No such file or directory"
    ]


@needs_analyze
def test_security_exposure_is_at_most_3() -> None:
    assert ANALYZE is not None
    result = subprocess.run(
        [ANALYZE, "security", "--offline=true", "--no-pager", str(UNIT)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    match = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", result.stdout)
    assert match is not None, result.stdout + result.stderr
    exposure = float(match.group(1))
    print(f"systemd-analyze security exposure: {exposure}")
    assert exposure <= 3.0


MDWE_CHILD = """
import ctypes, mmap, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
    print("unsupported", ctypes.get_errno()); sys.exit(3)
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    print("W+X mapping allowed"); sys.exit(4)
except OSError:
    pass
import casadi as ca, cv2, numpy as np, zenoh
x = ca.MX.sym("x", 2)
nlp = {"x": x, "f": (x[0] - 1) ** 2 + (x[1] + 2) ** 2, "g": x[0] + x[1]}
out = []
for name, opts in (
    ("ipopt", {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}),
    ("sqpmethod", {"qpsol": "qrqp", "print_time": 0, "print_header": False,
                   "print_iteration": False, "print_status": False,
                   "qpsol_options": {"print_iter": False, "print_header": False}}),
):
    sol = ca.nlpsol("s", name, nlp, opts)(x0=[0, 0], lbg=-10, ubg=10)
    out.append([round(float(v), 6) for v in np.array(sol["x"]).ravel()])
ok, jpg = cv2.imencode(".jpg", np.full((48, 64, 3), 128, np.uint8))
out.append(list(cv2.imdecode(jpg, cv2.IMREAD_GRAYSCALE).shape))
conf = zenoh.Config()
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
zenoh.open(conf).close()
print("ok", out)
"""


def test_the_stack_runs_without_writable_executable_memory() -> None:
    # MemoryDenyWriteExecute=yes in the unit: the kernel's PR_SET_MDWE is the same refusal
    # (systemd implements it with seccomp on mmap/mprotect), applied here to a child that then
    # runs what the service runs. The W+X probe proves the refusal is active.
    result = subprocess.run(
        [sys.executable, "-c", MDWE_CHILD],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    if result.returncode == 3:
        pytest.skip(f"kernel without PR_SET_MDWE (Linux >= 6.3): {result.stdout.strip()}")
    assert result.returncode == 0, result.stdout + result.stderr
    last = result.stdout.strip().splitlines()[-1]
    assert last == "ok [[1.0, -2.0], [1.0, -2.0], [48, 64]]"
