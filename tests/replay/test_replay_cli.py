"""``auv-servo replay`` end to end on recordings of a vision-in-the-loop run.

The live run below is the closed loop of ``sim --vision`` made by hand with the real parts
(perturbed plant, synthetic camera, VTA, scheduler), one frame per sample, so that the test does
not depend on how ``sim`` wires its recorder. Its recording must replay to the same decisions,
sample for sample, in every container.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from controller.config import Config, load_config
from controller.model import Plant
from controller.records import Decision, Frame, Measurement, State
from controller.scheduler import Scheduler
from controller.vision.sensor import VisionSensor
from replay.bench import bench_replay
from replay.cli import register
from replay.decisions import decisions_digest, read_decisions_jsonl
from replay.errors import OutputError
from replay.golden import read_golden, write_golden
from replay.record import record_run
from replay.run import replay_bag

STEPS = 30
DATA = Path(__file__).resolve().parent.parent / "data" / "rosbag2"


@dataclass(frozen=True)
class LiveRun:
    cfg: Config
    frames: list[Frame]
    decisions: list[Decision]
    truth: list[tuple[int, State]]
    dt_ns: int


@pytest.fixture(scope="module")
def live() -> LiveRun:
    cfg = load_config("paper")
    dt_ns = round(cfg.model.dt * 1e9)
    sensor = VisionSensor(cfg)
    sched = Scheduler(cfg, t0_ns=0)
    plant = Plant.create(
        np.asarray(cfg.start.pose, dtype=np.float64),
        cfg.model.dt,
        cfg.disturbance,
        cfg.scenario.seed,
    )
    frames, decisions, truth = [], [], []
    for k in range(STEPS):
        x = State(*(float(v) for v in plant.x))
        frame, _ = sensor.render(x, seed=k, stamp_ns=k * dt_ns)
        frames.append(frame)
        truth.append((k * dt_ns, x))

        def measure(prior: State | None, f: Frame = frame) -> Measurement:
            # as controller.vision.loop.vision_factory measures: the VTA vouches for pose_error_m
            meas = sensor.from_frame(f, prior)
            return dataclasses.replace(meas, error_bound=cfg.vision.pose_error_m)

        decision = sched.step(k, measure)
        decisions.append(decision)
        plant.step(np.asarray(decision.command, dtype=np.float64))
    assert 2 < sum(d.triggered for d in decisions) < STEPS  # self-triggered: some, not all
    return LiveRun(cfg=cfg, frames=frames, decisions=decisions, truth=truth, dt_ns=dt_ns)


@pytest.fixture(scope="module")
def recordings(live: LiveRun, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("recordings")
    paths = {
        "mcap": root / "run.mcap",
        "rosbag1": root / "run.bag",
        "rosbag2-sqlite3": root / "run_sqlite3",
        "rosbag2-mcap": root / "run_mcap",
    }
    for kind, path in paths.items():
        record_run(
            path,
            frames=live.frames,
            decisions=live.decisions,
            dt_ns=live.dt_ns,
            ground_truth=live.truth,
            storage="mcap" if kind == "rosbag2-mcap" else "sqlite3",
        )
    return paths


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="auv-servo")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["replay", *argv])
    code: int = args.func(args)
    return code


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict[str, object], str]:
    code = _cli(*argv, "--json")
    captured = capsys.readouterr()
    return code, json.loads(captured.out) if captured.out else {}, captured.err


def test_every_container_reproduces_the_live_decisions(
    live: LiveRun, recordings: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = str(load_config("paper").source)
    digests = {}
    for kind, path in recordings.items():
        code, out, err = _json(capsys, str(path), "--config", scenario)
        assert code == 0, err
        assert out["bag"] == str(path)
        assert out["frames"] == STEPS
        assert out["samples"] == STEPS
        assert out["triggers"] == sum(d.triggered for d in live.decisions)
        assert out["recorded_mismatches"] == 0
        assert out["mismatches"] is None
        digests[kind] = out["decisions_digest"]
    assert set(digests.values()) == {decisions_digest(live.decisions)}


def test_frames_are_decoded_only_at_triggers(live: LiveRun, recordings: dict[str, Path]) -> None:
    sensor = VisionSensor(live.cfg)
    seen: list[int] = []

    def counting(frame: Frame, prior: State | None) -> Measurement:
        seen.append(frame.stamp_ns)
        return sensor.from_frame(frame, prior)

    result = replay_bag(recordings["rosbag1"], live.cfg, sensor=counting, keep_frames=True)
    trigger_stamps = [d.stamp_ns for d in result.decisions if d.triggered]
    assert seen == trigger_stamps  # one decode per trigger, of the frame of that sample
    assert [t.k for t in result.triggered] == [d.k for d in result.decisions if d.triggered]
    assert result.realtime_factor > 1.0


def test_golden_update_check_and_divergence(
    live: LiveRun, recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, golden = str(recordings["mcap"]), tmp_path / "run.golden.jsonl"
    scenario = str(live.cfg.source)
    code, out, _ = _json(
        capsys, bag, "--config", scenario, "--golden", str(golden), "--update-golden"
    )
    assert code == 0
    assert out["golden_update"] == (
        f"{golden}: new golden file, {STEPS} samples, {out['triggers']} triggers"
    )
    assert [d.k for d in read_golden(golden)] == list(range(STEPS))
    code, out, _ = _json(capsys, bag, "--config", scenario, "--golden", str(golden))
    assert (code, out["mismatches"], out["first_mismatch"]) == (0, 0, None)
    # A golden that expects a trigger where the code does not trigger: exit 1, both values shown.
    k = next(d.k for d in live.decisions if not d.triggered)
    tampered = [dataclasses.replace(d, triggered=True) if d.k == k else d for d in live.decisions]
    write_golden(golden, tampered)
    before = golden.read_bytes()
    code, out, err = _json(capsys, bag, "--config", scenario, "--golden", str(golden))
    assert code == 1
    assert out["mismatches"] == 1
    assert f"sample k={k}: triggered: golden true, replay false" in err
    assert golden.read_bytes() == before  # a check never rewrites the golden
    code, out, _ = _json(
        capsys, bag, "--config", scenario, "--golden", str(golden), "--update-golden"
    )
    assert code == 0
    assert f"no longer triggers at k = {k}" in str(out["golden_update"])


def test_decision_logs(
    live: LiveRun, recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag, scenario = str(recordings["rosbag2-mcap"]), str(live.cfg.source)
    assert _cli(bag, "--config", scenario, "--out", str(tmp_path / "d.jsonl"), "--quiet") == 0
    logged = read_decisions_jsonl(tmp_path / "d.jsonl")
    assert decisions_digest(logged) == decisions_digest(live.decisions)
    assert _cli(bag, "--config", scenario, "--out", str(tmp_path / "d.mcap"), "--quiet") == 0
    text = capsys.readouterr().out
    assert f"decisions written to {tmp_path / 'd.mcap'}" in text
    from mcap.reader import make_reader

    with (tmp_path / "d.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts["/servo/decision"] == STEPS
    assert counts["/camera/trigger/image"] == sum(d.triggered for d in live.decisions)


def test_recorded_decisions_that_the_code_no_longer_takes(
    live: LiveRun, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    k = next(d.k for d in live.decisions if d.triggered and d.k > 0)
    stale = [dataclasses.replace(d, d=7) if d.k == k else d for d in live.decisions]
    path = tmp_path / "stale.mcap"
    record_run(path, frames=live.frames, decisions=stale, dt_ns=live.dt_ns)
    scenario = str(live.cfg.source)
    code, out, err = _json(capsys, str(path), "--config", scenario)
    assert code == 1
    assert out["recorded_mismatches"] == 1
    assert f"decisions recorded in {path}" in err
    assert f"sample k={k}: d: golden 7" in err
    code, out, _ = _json(capsys, str(path), "--config", scenario, "--ignore-recorded")
    assert (code, out["recorded_mismatches"]) == (0, None)


def test_bad_input_exits_2_naming_the_problem_and_writes_nothing(
    live: LiveRun, recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = str(live.cfg.source)
    golden, log = tmp_path / "g.jsonl", tmp_path / "log.mcap"
    truncated = tmp_path / "cut.bag"
    raw = recordings["rosbag1"].read_bytes()
    truncated.write_bytes(raw[: len(raw) // 2])
    notabag = tmp_path / "folder"
    notabag.mkdir()
    talker = tmp_path / "talker"
    shutil.copytree(DATA / "talker_mcap", talker)
    bad_config = tmp_path / "bad.toml"
    bad_config.write_text("[model]\ndt = -1.0\n")
    writes = ["--golden", str(golden), "--update-golden", "--out", str(log)]
    good = str(recordings["mcap"])
    cases = [
        ([str(truncated), *writes], [str(truncated), "truncated or corrupt ROS 1 bag"]),
        ([str(notabag), *writes], [str(notabag), "not a rosbag2 bag"]),
        ([str(talker), *writes], [str(talker), "no image topic", "/topic (std_msgs/msg/String"]),
        ([str(tmp_path / "nope.mcap"), *writes], ["nope.mcap: no such file or directory"]),
        ([good, "--topic", "/cam", *writes], [good, "no topic '/cam'"]),
        ([good, "--update-golden", "--out", str(log)], ["--update-golden needs --golden"]),
        ([good, "--out", str(tmp_path / "x.txt")], ["x.txt: expected a .jsonl or .mcap"]),
        ([good, "--golden", str(tmp_path / "missing.jsonl"), "--out", str(log)], ["missing.jsonl"]),
    ]
    for argv, expected in cases:
        code = _cli(*argv, "--config", scenario)
        err = capsys.readouterr().err
        assert code == 2, (argv, err)
        for text in expected:
            assert text in err, (argv, err)
        assert not golden.exists()
        assert not log.exists()
    code = _cli(good, "--config", str(bad_config), *writes)
    err = capsys.readouterr().err
    assert code == 2
    assert str(bad_config) in err
    assert "dt" in err
    assert not golden.exists()
    assert not log.exists()


def test_record_run_refuses_frames_that_would_shift_the_samples(
    live: LiveRun, tmp_path: Path
) -> None:
    path = tmp_path / "r.mcap"
    with pytest.raises(OutputError, match="first frame is stamped 150000000 ns"):
        record_run(path, frames=live.frames[1:], decisions=live.decisions, dt_ns=live.dt_ns)
    late = dataclasses.replace(live.frames[0], stamp_ns=STEPS * live.dt_ns)
    with pytest.raises(OutputError, match="replay would decide one sample more"):
        record_run(path, frames=[*live.frames, late], decisions=live.decisions, dt_ns=live.dt_ns)
    assert not path.exists()


def test_bench_replay(live: LiveRun, recordings: dict[str, Path]) -> None:
    out = bench_replay([recordings["mcap"], recordings["rosbag1"]], live.cfg, repeat=1)
    rows = out["bags"]
    assert isinstance(rows, list)
    assert [r["samples"] for r in rows] == [STEPS, STEPS]
    assert out["realtime_factor"] == min(r["realtime_factor"] for r in rows)
    assert float(str(out["frames_per_s"])) > 0
