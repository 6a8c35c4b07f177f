"""Camera vision in the closed loop (issue 7): settings, the camera's clock, the controller's
head/support estimate, the node graph against the in-process loop, the CLI and the
robustness study."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from biped_control.errors import ControlError
from biped_control.head_feedback import HeadFeedback
from biped_control.loop import ClosedLoop
from biped_control.params import control_params
from vla_biped.nodes.graph import run_graph
from vla_biped.ros.recorder import read_bag
from biped_vision.errors import VisionConfigError
from biped_vision.simulated import SimulatedVision, VisionSettings

DT = 200_000


# ------------------------------------------------------------------ settings and clock

@pytest.mark.parametrize("kw, field", [
    (dict(frame_rate_hz=30.0), "vision.frame_rate_hz"), (dict(frame_rate_hz=0.0), "vision.frame_rate_hz"),
    (dict(pixel_noise_px=-1.0), "vision.pixel_noise_px"), (dict(latency_s=math.nan), "vision.latency_s"),
    (dict(policy="guess"), "vision.policy"), (dict(target="moon"), "vision.target"),
    (dict(seed=-3), "vision.seed"), (dict(mode="lidar"), "vision.mode")])
def test_bad_vision_settings_name_the_field(kw, field):
    with pytest.raises(VisionConfigError) as e:
        VisionSettings(mode=kw.pop("mode", "camera"), **kw).validate(dt_ns=DT)
    assert e.value.field == field


def test_frame_rate_error_suggests_rates_on_the_grid():
    with pytest.raises(VisionConfigError, match=r"29\.94.*30\.12"):
        VisionSettings(mode="camera", frame_rate_hz=30.0).validate(dt_ns=DT)


def _upright(t_ns):
    """A head 3 m in front of the default board, drifting slowly forward."""
    return np.eye(3), np.array([0.0, 0.1 * t_ns * 1e-9, 1.6])


def test_camera_clock_captures_releases_and_stamps():
    sv = SimulatedVision(VisionSettings(mode="camera", frame_rate_hz=100.0, latency_s=0.0301,
                                        pixel_noise_px=0.0), dt_ns=DT)
    got = []
    for k in range(0, 400):                 # every period of 80 ms
        t = k * DT
        R, p = _upright(t)
        est = sv.update(t_ns=t, W_R_H=R, W_p_H=p)
        if est is not None:
            got.append((t, est))
    # frames every 10 ms, each out at the first period >= capture + 30.1 ms, stamped with
    # the capture time; zero noise: the true pose at the capture time
    assert [e.t_ns for _, e in got] == [k * 10_000_000 for k in range(len(got))]
    assert all(t == sv.release_ns(e.t_ns) == e.t_ns + 30_200_000 for t, e in got)
    for _, e in got:
        R, p = _upright(e.t_ns)
        assert not e.lost and np.abs(e.W_p_H - p).max() < 1e-9
    st = sv.stats()
    assert st["frames"] == len(got) and st["lost_frames"] == 0 and st["position_error_max_m"] < 1e-9


def test_next_call_covers_every_capture_and_release():
    sv = SimulatedVision(VisionSettings(mode="camera", latency_s=0.025), dt_ns=DT)
    calls, t = [], 0
    while t < 60_000_000:
        calls.append(t)
        sv.update(t_ns=t, W_R_H=np.eye(3), W_p_H=np.array([0.0, 0.0, 1.6]))
        t = sv.next_call_ns(t)
    caps = [k * 10_000_000 for k in range(6)]
    rels = [c + 25_000_000 for c in caps if c + 25_000_000 < 60_000_000]
    assert calls == sorted(set(caps + rels))


def test_head_turned_away_loses_the_frame():
    sv = SimulatedVision(VisionSettings(mode="camera", latency_s=0.0), dt_ns=DT)
    back = np.diag([-1.0, -1.0, 1.0])     # looking backwards: the board is behind the camera
    est = sv.update(t_ns=0, W_R_H=back, W_p_H=np.array([0.0, 0.0, 1.6]))
    assert est.lost and "too few points" in est.reason
    assert sv.stats()["lost_frames"] == 1


def test_overhead_target_is_seen_when_the_head_yaws():
    sv = SimulatedVision(VisionSettings(mode="camera", latency_s=0.0, pixel_noise_px=0.0, target="overhead"),
                         dt_ns=DT)
    c, s = math.cos(2.0), math.sin(2.0)    # 115 deg of yaw
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    est = sv.update(t_ns=0, W_R_H=R, W_p_H=np.array([0.1, 0.2, 1.65]))
    assert not est.lost and np.abs(est.W_p_H - [0.1, 0.2, 1.65]).max() < 1e-9


# ------------------------------------------------------------------ the controller's estimate

def test_head_feedback_hold_and_predict():
    fb = HeadFeedback(policy="hold", W_support0=[0.0, 0.1, 0.0])
    assert fb.vmode == 2 and np.all(fb.vc == 0)      # before any estimate: kinematics
    fb.on_estimate(0, [0.0, 0.2, 1.6])
    assert fb.vmode == 1 and np.allclose(fb.vc, [0.0, 0.2, 1.6])
    pr = HeadFeedback(policy="predict", W_support0=[0.0, 0.0, 0.0])
    pr.record_kinematic_head(10, [0.0, 0.19, 1.6])
    pr.on_estimate(10, [0.0, 0.2, 1.61])
    assert pr.vmode == 2 and np.allclose(pr.vc, [0.0, 0.01, 0.01])
    with pytest.raises(ControlError, match="no kinematic head point"):
        pr.on_estimate(20, [0.0, 0.2, 1.6])
    pr.on_support_change([0.0, 0.3, 0.0])
    assert np.allclose(pr.W_est, [0.0, 0.3, 0.0])


def test_dead_reckoned_support_is_off_by_the_unmeasured_slip_only(model):
    """Through support exchanges and repivots the dead-reckoned support point stays equal to
    the true one except along y by the slip the supports accumulated (y1, not measured);
    the kinematic shift at a change is taken at the end of its period (< 1 mm of motion)."""
    params = control_params(model.config, case=4)
    loop = ClosedLoop(model, params, duration_ns=7_000_000_000,
                      vision=VisionSettings(mode="camera", target="overhead"))
    rows = []
    orig = loop._after_step
    phase = {"root": loop.plant.root, "y1_start": loop.plant.q[0], "y1_last": loop.plant.q[0], "acc": 0.0}

    def after():
        pl = loop.plant
        if pl.root != phase["root"]:
            phase["acc"] += phase["y1_last"] - phase["y1_start"]
            phase["root"], phase["y1_start"] = pl.root, pl.q[0]
        orig()
        phase["y1_last"] = pl.q[0]
        true = pl.W_p_root + np.array([0.0, pl.q[0], 0.0])
        err = true - loop.feedback.W_est
        rows.append((err, phase["acc"] + pl.q[0] - phase["y1_start"]))
    loop._after_step = after
    res = loop.run()
    assert res.plant.steps >= 1, "the scenario must cross a support exchange"
    err = np.array([e for e, _ in rows])
    slip = np.array([s for _, s in rows])
    assert np.abs(err[:, [0, 2]]).max() < 1e-3
    assert np.abs(err[:, 1] - slip).max() < 1e-3


# ------------------------------------------------------------------ graph == in-process

@pytest.mark.parametrize("policy, target", [("hold", "ahead"), ("predict", "overhead")])
def test_camera_graph_equals_in_process_loop(model, tmp_path, policy, target):
    params = control_params(model.config, case=4)
    v = VisionSettings(mode="camera", policy=policy, target=target, latency_s=0.013, pixel_noise_px=1.0, seed=3)
    dur = 400_000_000
    loop = ClosedLoop(model, params, duration_ns=dur, vision=v).run()
    summary, g = run_graph(model, params, dur, tmp_path, True, case=4, vision=v, handle_signals=False)
    assert np.array_equal(loop.log, g.log), "same torques -> same state, period by period"
    assert loop.vision == summary["vision"]
    # frames captured every 10 ms and out 13.2 ms later, up to t = 0.4 s
    assert summary["vision"]["frames"] == 39 and summary["vision"]["mode"] == "camera"
    # the estimates are stamped with their image times and recorded when released
    head = [(m.log_time_ns, m.msg) for m in read_bag(g.bag, topics=["/head_pose"])]
    stamps = [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for _, msg in head]
    assert stamps == [k * 10_000_000 for k in range(len(stamps))]
    assert all(lt == -(-(s + 13_000_000) // 200_000) * 200_000 for (lt, _), s in zip(head, stamps))
    cov = np.array(head[0][1].pose.covariance).reshape(6, 6)
    assert np.all(np.diag(cov) > 0) and np.allclose(cov, cov.T)
    truth = list(read_bag(g.bag, topics=["/head_pose/ground_truth"]))
    # decimated (ground_truth_decimation: 50 periods, 100 Hz); the camera takes the state
    assert len(truth) == dur // (50 * 200_000) + 1
    status = [m.msg for m in read_bag(g.bag, topics=["/head_pose/status"])]
    assert status[0].name == "vision_mode" and status[0].message == "camera"
    lost = [m for m in status if m.name == "frame_lost"]
    assert len(lost) == summary["vision"]["lost_frames"]
    # bag replay: the vision settings and frame counts come back from the bag alone
    from vla_biped.analysis.replay import replay
    from vla_biped.analysis.report import vision_of

    got = vision_of(replay(g.bag, model))
    want = summary["vision"]
    assert got == {k: want[k] for k in ("mode", "pixel_noise_px", "frame_rate_hz", "latency_s", "seed", "target",
                                         "frames", "lost_frames")}


def test_ideal_mode_is_the_walking_issue_loop(model):
    params = control_params(model.config, case=4)
    a = ClosedLoop(model, params, duration_ns=300_000_000).run()
    b = ClosedLoop(model, params, duration_ns=300_000_000, vision=VisionSettings()).run()
    assert np.array_equal(a.log, b.log) and b.vision is None


def test_zero_noise_camera_estimates_are_exact_in_a_walk(model):
    params = control_params(model.config, case=4)
    res = ClosedLoop(model, params, duration_ns=500_000_000,
                     vision=VisionSettings(mode="camera", pixel_noise_px=0.0, target="overhead")).run()
    st = res.vision
    assert st["frames"] == 49 and st["lost_frames"] == 0      # 20 ms latency: 0..0.48 s are out
    assert st["position_error_max_m"] < 1e-8 and st["rotation_error_rms_deg"] < 1e-6


# ------------------------------------------------------------------ CLI

def _cli(*args, cwd):
    # a hung run fails the test (TimeoutExpired) instead of holding the suite
    return subprocess.run([sys.executable, "-m", "vla_biped", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)   # a cold numba cache compiles for minutes on a loaded machine


def test_walk_cli_camera_flags(tmp_path):
    out = tmp_path / "w"
    r = _cli("walk", "--duration", "0.2", "--no-bag", "--no-plots", "--vision", "camera", "--pixel-noise", "1.5",
             "--frame-rate", "50", "--latency", "0.01", "--vision-policy", "predict", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    v = json.loads((out / "summary.json").read_text())["vision"]
    assert (v["mode"], v["pixel_noise_px"], v["frame_rate_hz"], v["latency_s"], v["policy"]) == \
        ("camera", 1.5, 50.0, 0.01, "predict")
    assert v["frames"] == 10 and v["position_error_rms_m"] is not None
    r = _cli("walk", "--duration", "0.1", "--latency", "0.1", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2 and "--latency needs --vision camera" in r.stderr
    r = _cli("walk", "--duration", "0.1", "--vision", "camera", "--frame-rate", "30", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2 and "--frame-rate" in r.stderr and "29.94" in r.stderr


def test_robustness_cli_writes_table_and_heat_maps(tmp_path):
    out = tmp_path / "rb"
    r = _cli("robustness", "--duration", "0.2", "--noise", "0,2", "--latency", "0,0.02", "--jobs", "1",
             "--out", str(out), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    study = json.loads((out / "robustness.json").read_text())
    assert len(study["cells"]) == 4 and study["reference"]["runs"] == 1
    assert {(c["pixel_noise_px"], c["latency_s"]) for c in study["cells"]} == {(0, 0), (0, 0.02), (2, 0), (2, 0.02)}
    md = (out / "robustness.md").read_text()
    assert "| latency [s] \\ noise [px] | 0 | 2 |" in md and "Ideal vision (reference)" in md
    for m in ("survival_s", "forward_progress_m", "average_power_abs_w"):
        assert (out / f"robustness_{m}.png").stat().st_size > 1000
    r = _cli("robustness", "--noise", "a,b", "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2 and "--noise" in r.stderr
