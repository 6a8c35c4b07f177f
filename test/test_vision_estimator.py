"""Camera-based head-pose estimator (issue 7): projection, accuracy, statistical
consistency, convergence basin, loss of track, frame timing and the ideal mode.

Measured convergence basin (default 16-point 3-D board, zero noise, 300 random starts
per level, perturbation of the warm start = a translation of the stated length in a
random direction and a rotation of the stated angle about a random axis):

* 3 m range (the walk's start): every start converged up to 0.9 m + 54 deg combined,
  and for a rotation alone up to 60 deg or a translation alone up to 1 m (the largest
  tried); the first failures (1 %) come at 0.95 m + 57 deg, as "did not converge in
  20 iterations".
* 2 m range: every start converged up to 0.8 m + 48 deg combined (first failures at
  0.85 m + 51 deg), and for a rotation alone up to 60 deg or a translation alone up
  to 1 m.
* 1 m range: every start converged up to 0.45 m + 27 deg; at 0.5 m + 30 deg 4 % fail
  because the warm start already puts model points behind the camera (not a solver
  failure), for a translation alone from 0.7 m, for a rotation alone from 57 deg.

With 0.5 px noise the edges are the same to within 1 start in 300.
:func:`test_convergence_basin` checks 20 cm + 15 deg at 1, 2 and 3 m range, with
margin inside that basin.
"""

import math

import numpy as np
import pytest

from biped_vision.camera import (CameraRig, PinholeCamera, Target, default_target,
                                 simulate_frame)
from biped_vision.errors import (FrameTimingError, VisionConfigError, VisionError,
                                 VisionInputError)
from biped_vision.estimator import (HeadPoseEstimator, estimate_pose, interpolate_pose,
                                    pose_error, so3_exp, so3_log, time_estimate_us)

RIG = CameraRig()
TARGET = default_target()
W_P_H_START = np.array([0.0, 0.0, 1.58])  # head centre at the walk's start [m]


def _unit(rng):
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _random_truth(rng, *, y_range=(0.0, 2.0)):
    """A head pose along the walk: 1-3 m from the board, a few degrees off upright."""
    W_p_H = np.array([rng.uniform(-0.1, 0.1), rng.uniform(*y_range), 1.58 + rng.uniform(-0.05, 0.05)])
    W_R_H = so3_exp(w=rng.normal(size=3) * np.deg2rad(3.0))
    return W_R_H, W_p_H


def _perturb(rng, W_R_H, W_p_H, *, dp, dtheta):
    """Warm start off by exactly ``dp`` [m] and ``dtheta`` [rad] in random directions."""
    return so3_exp(w=_unit(rng) * dtheta) @ W_R_H, W_p_H + _unit(rng) * dp


def _estimate(frame, W_R_H0, W_p_H0, sigma, **kw):
    return estimate_pose(uv=frame.uv, point_ids=frame.point_ids, target=TARGET, rig=RIG,
                         W_R_H0=W_R_H0, W_p_H0=W_p_H0, pixel_noise_px=sigma, **kw)


def _chi2_interval(k, p_lo=0.025, p_hi=0.975):
    """Wilson-Hilferty approximation of the chi-square quantiles with k dof (accurate
    to ~1e-3 relative for k in the thousands)."""
    z = {0.025: -1.959963984540054, 0.975: 1.959963984540054}
    q = lambda zz: k * (1.0 - 2.0 / (9.0 * k) + zz * math.sqrt(2.0 / (9.0 * k))) ** 3
    return q(z[p_lo]), q(z[p_hi])


# --------------------------------------------------------------------------- camera


def test_default_rig_looks_forward_along_world_y():
    cam = RIG.camera
    W_R_H, W_p_H = np.eye(3), W_P_H_START
    W_p = np.array([[0.0, 3.0, 1.58],    # straight ahead
                    [0.5, 3.0, 1.58],    # to the right
                    [0.0, 3.0, 2.00],    # above
                    [0.0, -1.0, 1.58]])  # behind
    uv, valid = RIG.project_world(W_p=W_p, W_R_H=W_R_H, W_p_H=W_p_H)
    np.testing.assert_allclose(uv[0], [cam.cx, cam.cy], atol=1e-12)
    assert uv[1, 0] > cam.cx and uv[1, 1] == pytest.approx(cam.cy)
    assert uv[2, 1] < cam.cy and uv[2, 0] == pytest.approx(cam.cx)
    assert valid.tolist() == [True, True, True, False]
    assert np.isnan(uv[3]).all()
    np.testing.assert_allclose(uv[1, 0] - cam.cx, cam.fx * 0.5 / 3.0, rtol=1e-12)


def test_project_flags_points_outside_the_image():
    cam = PinholeCamera(fx=100.0, fy=100.0, cx=50.0, cy=40.0, width=100, height=80)
    uv, valid = cam.project(C_p=[[0.0, 0.0, 1.0], [0.51, 0.0, 1.0], [0.0, -0.41, 1.0],
                                 [0.0, 0.0, 0.01]])
    assert valid.tolist() == [True, False, False, False]
    np.testing.assert_allclose(uv[1], [101.0, 40.0])


def test_default_target_is_16_points_3m_ahead_and_visible_along_the_walk():
    assert TARGET.n_points == 16
    np.testing.assert_allclose(TARGET.W_p.mean(axis=0)[[0, 2]], [0.0, 1.6], atol=1e-12)
    assert np.ptp(TARGET.W_p[:, 0]) == pytest.approx(0.56) and np.ptp(TARGET.W_p[:, 1]) == pytest.approx(0.3)
    for y in (0.0, 1.0, 2.0):
        f = simulate_frame(W_R_H=np.eye(3), W_p_H=[0.0, y, 1.58], rng=None, pixel_noise_px=0.0)
        assert f.n_points == 16, y
    moved = Target.board(W_p_centre=(1.0, 8.0, 1.5), relief=0.0)
    np.testing.assert_allclose(moved.W_p.mean(axis=0), [1.0, 8.0, 1.5], atol=1e-12)


def test_simulated_noise_is_seeded_and_has_the_stated_scale():
    f1 = simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=np.random.default_rng(3), pixel_noise_px=0.5)
    f2 = simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=np.random.default_rng(3), pixel_noise_px=0.5)
    np.testing.assert_array_equal(f1.uv, f2.uv)
    clean = simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=None, pixel_noise_px=0.0)
    rng = np.random.default_rng(4)
    d = np.concatenate([(simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=rng,
                                        pixel_noise_px=0.5).uv - clean.uv).ravel() for _ in range(200)])
    assert d.std() == pytest.approx(0.5, rel=0.05) and abs(d.mean()) < 0.02


# --------------------------------------------------------------------------- (a) accuracy


def test_zero_noise_recovers_the_true_pose_from_a_perturbed_start():
    rng = np.random.default_rng(101)
    for _ in range(20):
        W_R_H, W_p_H = _random_truth(rng)
        frame = simulate_frame(W_R_H=W_R_H, W_p_H=W_p_H, rng=rng, pixel_noise_px=0.0)
        R0, p0 = _perturb(rng, W_R_H, W_p_H, dp=0.05, dtheta=np.deg2rad(3.0))
        est = _estimate(frame, R0, p0, 0.0)
        assert not est.lost and est.converged, est.reason
        e = pose_error(W_R_H=est.W_R_H, W_p_H=est.W_p_H, W_R_H_ref=W_R_H, W_p_H_ref=W_p_H)
        assert np.abs(e[:3]).max() < 1e-9 and np.abs(e[3:]).max() < 1e-9, e
        assert est.rms_px < 1e-9 and est.n_points == 16 and 1 <= est.iterations <= 10
        np.testing.assert_array_equal(est.covariance, np.zeros((6, 6)))


# --------------------------------------------------------------------------- (b) statistics


def test_noisy_estimates_are_unbiased_and_their_covariance_is_consistent():
    rng = np.random.default_rng(2024)
    n, sigma = 500, 0.5
    errors, nees = np.empty((n, 6)), np.empty(n)
    for i in range(n):
        W_R_H, W_p_H = _random_truth(rng)
        frame = simulate_frame(W_R_H=W_R_H, W_p_H=W_p_H, rng=rng, pixel_noise_px=sigma)
        R0, p0 = _perturb(rng, W_R_H, W_p_H, dp=0.05, dtheta=np.deg2rad(3.0))
        est = _estimate(frame, R0, p0, sigma)
        assert not est.lost, est.reason
        P = est.covariance
        np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.abs(P).max())
        errors[i] = pose_error(W_R_H=est.W_R_H, W_p_H=est.W_p_H, W_R_H_ref=W_R_H, W_p_H_ref=W_p_H)
        nees[i] = errors[i] @ np.linalg.solve(P, errors[i])
    # Unbiased: every component's mean within 3 standard errors of 0.
    se = errors.std(axis=0, ddof=1) / math.sqrt(n)
    assert (np.abs(errors.mean(axis=0)) < 3.0 * se).all(), (errors.mean(axis=0), se)
    # Consistent: the sum of NEES ~ chi^2(6 n), two-sided 95 % interval.
    lo, hi = _chi2_interval(6 * n)
    assert lo / n == pytest.approx(5.70, abs=0.01) and hi / n == pytest.approx(6.31, abs=0.01)
    assert lo <= nees.sum() <= hi, nees.mean()


# --------------------------------------------------------------------------- (c) basin


@pytest.mark.parametrize("y", [0.0, 1.0, 2.0])  # 3, 2 and 1 m from the board
def test_convergence_basin(y):
    """From warm starts 20 cm and 15 deg off (random directions) the solve converges to
    the true pose; see the module docstring for the basin measured."""
    rng = np.random.default_rng(7 + int(10 * y))
    W_R_H, W_p_H = np.eye(3), np.array([0.0, y, 1.58])
    frame = simulate_frame(W_R_H=W_R_H, W_p_H=W_p_H, rng=rng, pixel_noise_px=0.0)
    for _ in range(100):
        R0, p0 = _perturb(rng, W_R_H, W_p_H, dp=0.20, dtheta=np.deg2rad(15.0))
        est = _estimate(frame, R0, p0, 0.5)
        assert not est.lost, est.reason
        e = pose_error(W_R_H=est.W_R_H, W_p_H=est.W_p_H, W_R_H_ref=W_R_H, W_p_H_ref=W_p_H)
        assert np.abs(e).max() < 1e-9


# --------------------------------------------------------------------------- (d) lost


def _in_view_by_hand(W_p_H, yaw_deg):
    """How many board points a 640 x 480 pinhole (f = 400 px, centre (320, 240), near 0.05 m;
    the defaults of PinholeCamera) at the head centre sees, the head turned by ``yaw_deg``
    about world z: written out here from the camera model (optical axis the head's forward
    +y, image x its +x, image y its -z), not with the package's projection."""
    c, s_ = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    fwd, right, down = np.array([-s_, c, 0.0]), np.array([c, s_, 0.0]), np.array([0.0, 0.0, -1.0])
    n = 0
    for P in TARGET.W_p:
        d = P - np.asarray(W_p_H, float)
        z = d @ fwd
        if z <= 0.05:
            continue
        u, v = 320.0 + 400.0 * (d @ right) / z, 240.0 + 400.0 * (d @ down) / z
        n += (0.0 <= u < 640.0) and (0.0 <= v < 480.0)
    return n


@pytest.mark.parametrize("W_p_H, yaw_deg, n_seen", [
    ([0.0, 3.5, 1.58], 0.0, 0),    # walked past the board
    ([0.0, 0.0, 1.58], 90.0, 0),   # looking sideways
    ([0.0, 2.6, 1.58], 0.0, 4),    # too close: most of the board out of the image
])
def test_out_of_view_is_lost_with_a_reason(W_p_H, yaw_deg, n_seen):
    W_R_H = so3_exp(w=[0.0, 0.0, np.deg2rad(yaw_deg)])
    frame = simulate_frame(W_R_H=W_R_H, W_p_H=W_p_H, rng=np.random.default_rng(0), pixel_noise_px=0.5)
    assert n_seen == _in_view_by_hand(W_p_H, yaw_deg)       # the parameter's count, derived
    assert frame.n_points == n_seen
    est = _estimate(frame, W_R_H, np.asarray(W_p_H, float), 0.5)
    assert est.lost and not est.converged
    assert est.reason == f"too few points: {n_seen} visible < min_points 6"
    assert np.isinf(np.diag(est.covariance)).all()
    np.testing.assert_array_equal(est.W_p_H, W_p_H)  # the warm start, i.e. the last known pose


def test_minimum_number_of_points_is_configurable():
    W_p_H = np.array([0.0, 2.5, 1.58])
    frame = simulate_frame(W_R_H=np.eye(3), W_p_H=W_p_H, rng=np.random.default_rng(0), pixel_noise_px=0.0)
    assert frame.n_points == 8 == _in_view_by_hand(W_p_H, 0.0)    # 0.5 m short of the board
    assert not _estimate(frame, np.eye(3), W_p_H + 0.01, 0.0).lost
    est = _estimate(frame, np.eye(3), W_p_H, 0.0, min_points=10)
    assert est.lost and "8 visible < min_points 10" in est.reason


def test_bad_solves_are_lost_with_a_reason():
    rng = np.random.default_rng(5)
    frame = simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=rng, pixel_noise_px=0.5)
    # Warm start facing backwards: the model points are behind the camera.
    est = _estimate(frame, so3_exp(w=[0.0, 0.0, math.pi]), W_P_H_START, 0.5)
    assert est.lost and "behind the camera" in est.reason
    # Out of iterations.
    R0, p0 = _perturb(rng, np.eye(3), W_P_H_START, dp=0.2, dtheta=np.deg2rad(15.0))
    est = _estimate(frame, R0, p0, 0.5, max_iter=1)
    assert est.lost and est.reason.startswith("did not converge in 1 iterations")
    # A gross mismatch (a point reported 40 px off) fails the residual gate.
    uv = frame.uv.copy()
    uv[3] += 40.0
    est = estimate_pose(uv=uv, point_ids=frame.point_ids, target=TARGET, rig=RIG, W_R_H0=np.eye(3),
                        W_p_H0=W_P_H_START, pixel_noise_px=0.5)
    assert est.lost and est.converged and "above the gate 2.5 px" in est.reason
    # Collinear model points: the pose is not observable.
    line = Target(W_p=np.column_stack([np.linspace(-0.3, 0.3, 8), np.full(8, 3.0), np.full(8, 1.6)]))
    f = simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=rng, pixel_noise_px=0.0, target=line)
    est = estimate_pose(uv=f.uv, point_ids=f.point_ids, target=line, rig=RIG, W_R_H0=np.eye(3),
                        W_p_H0=W_P_H_START + 0.01, pixel_noise_px=0.5)
    assert est.lost and "degenerate" in est.reason


def test_bad_inputs_raise_vision_errors_carrying_the_value():
    frame = simulate_frame(W_R_H=np.eye(3), W_p_H=W_P_H_START, rng=None, pixel_noise_px=0.0)
    with pytest.raises(VisionInputError, match="99"):
        estimate_pose(uv=frame.uv, point_ids=np.r_[frame.point_ids[:-1], 99], target=TARGET, rig=RIG,
                      W_R_H0=np.eye(3), W_p_H0=W_P_H_START, pixel_noise_px=0.5)
    with pytest.raises(VisionInputError, match="W_R_H0"):
        estimate_pose(uv=frame.uv, point_ids=frame.point_ids, target=TARGET, rig=RIG,
                      W_R_H0=2.0 * np.eye(3), W_p_H0=W_P_H_START, pixel_noise_px=0.5)
    with pytest.raises(VisionInputError, match="uv"):
        estimate_pose(uv=frame.uv[:, :1], point_ids=frame.point_ids, target=TARGET, rig=RIG,
                      W_R_H0=np.eye(3), W_p_H0=W_P_H_START, pixel_noise_px=0.5)
    with pytest.raises(VisionConfigError, match="-400"):
        PinholeCamera(fx=-400.0)
    with pytest.raises(VisionConfigError, match="frame_rate_hz"):
        HeadPoseEstimator(frame_rate_hz=0.0)
    assert issubclass(VisionInputError, VisionError) and issubclass(FrameTimingError, VisionError)


# --------------------------------------------------------------------------- (e) timing


def _truth_at(t_ns):
    """A head walking forward at 0.8 m/s while turning at a constant rate about a fixed
    axis: linear in position and geodesic in rotation, so interpolation is exact."""
    t = t_ns * 1e-9
    return so3_exp(w=np.array([0.2, -0.1, 0.3]) * t), np.array([0.02 * t, 0.8 * t, 1.58])


def _check_stamped(est, t_c):
    assert est is not None and est.t_ns == t_c and isinstance(est.t_ns, int)
    R, p = _truth_at(t_c)
    e = pose_error(W_R_H=est.W_R_H, W_p_H=est.W_p_H, W_R_H_ref=R, W_p_H_ref=p)
    assert not est.lost and np.abs(e).max() < 1e-9, (t_c, e)


def test_frames_at_100hz_with_20ms_latency():
    hpe = HeadPoseEstimator(frame_rate_hz=100.0, latency_s=0.020, pixel_noise_px=0.0, seed=1)
    period, latency = 10_000_000, 20_000_000
    seen = []
    for t in range(0, 200_000_001, 1_000_000):  # every 1 ms
        est = hpe.update(t_ns=t, W_R_H_true=_truth_at(t)[0], W_p_H_true=_truth_at(t)[1])
        if t >= latency and t % period == 0:
            _check_stamped(est, t - latency)  # = floor((t - latency) rate) / rate
            seen.append(est.t_ns)
        else:
            assert est is None, t
    assert seen == list(range(0, 180_000_001, period))


def test_irregular_calls_get_the_latest_available_frame_stamped_with_its_capture_time():
    hpe = HeadPoseEstimator(frame_rate_hz=100.0, latency_s=0.020, pixel_noise_px=0.0, seed=2)
    period, latency = 10_000_000, 20_000_000
    rng = np.random.default_rng(8)
    t, last_k, n_new = 0, None, 0
    while t < 400_000_000:
        est = hpe.update(t_ns=t, W_R_H_true=_truth_at(t)[0], W_p_H_true=_truth_at(t)[1])
        k = (t - latency) // period if t >= latency else None
        if k is not None and k != last_k:
            _check_stamped(est, k * period)
            last_k, n_new = k, n_new + 1
        else:
            assert est is None, t
        t += int(rng.integers(1_000_000, 7_000_000)) + int(rng.integers(0, 1000))  # 1-7 ms, odd ns
    assert n_new > 30


def test_non_integer_frame_period_and_zero_latency():
    hpe = HeadPoseEstimator(frame_rate_hz=30.0, latency_s=0.0, pixel_noise_px=0.0)
    stamps = []
    for t in range(0, 100_000_001, 200_000):  # 0.2 ms simulation steps
        est = hpe.update(t_ns=t, W_R_H_true=_truth_at(t)[0], W_p_H_true=_truth_at(t)[1])
        if est is not None:
            stamps.append(est.t_ns)
            assert t - est.t_ns < 200_000  # available at once, at the first step after capture
            _check_stamped(est, est.t_ns)
    assert stamps == [-(-k * 1_000_000_000 // 30) for k in range(4)]  # ceil(k / 30 s) in ns


def test_time_must_be_integer_ns_and_not_go_backwards():
    hpe = HeadPoseEstimator()
    with pytest.raises(FrameTimingError, match="0.01"):
        hpe.update(t_ns=0.01, W_R_H_true=np.eye(3), W_p_H_true=W_P_H_START)
    hpe.update(t_ns=np.int64(5_000_000), W_R_H_true=np.eye(3), W_p_H_true=W_P_H_START)
    with pytest.raises(FrameTimingError, match="4000000"):
        hpe.update(t_ns=4_000_000, W_R_H_true=np.eye(3), W_p_H_true=W_P_H_START)


def test_noisy_tracking_warm_starts_and_is_lost_after_walking_past_the_board():
    hpe = HeadPoseEstimator(pixel_noise_px=0.5, seed=3)
    results = []
    for t in range(0, 4_000_000_001, 5_000_000):  # walk 4 m at 1 m/s, steps of 5 ms
        p = np.array([0.0, 1e-9 * t, 1.58])
        est = hpe.update(t_ns=t, W_R_H_true=np.eye(3), W_p_H_true=p)
        if est is not None:
            results.append(est)
    # frame k is captured at k / 100 Hz and available 20 ms later (the defaults); with 5 ms
    # steps every frame is seen, the last one available by t = 4 s being floor((4 - 0.02) * 100)
    assert len(results) == math.floor((4.0 - 0.02) * 100.0) + 1 == 399
    good = [r for r in results if not r.lost]
    lost = [r for r in results if r.lost]
    # warm started from the last estimate, 1 cm behind at 1 m/s (plus the noise's wander of a
    # few mm), Gauss-Newton converges quadratically: the error squares from ~1e-2 to below the
    # 1e-10 step tolerance in about 4 iterations, one more to see the step vanish; 6 leaves one
    # of margin and stays far from the 20 (max_iter) a solve that does not converge would use
    assert all(2 <= r.iterations <= 6 for r in good)
    assert max(r.t_ns for r in good) < min(r.t_ns for r in lost)  # in view until ~0.45 m short of it
    assert 2.5e9 < min(r.t_ns for r in lost) < 2.7e9
    assert all(r.reason.startswith("too few points") for r in lost)
    err = np.array([r.W_p_H - [0.0, 1e-9 * r.t_ns, 1.58] for r in good])
    assert np.abs(err).max() < 0.1


# --------------------------------------------------------------------------- (f) ideal


def test_ideal_mode_returns_the_truth_stamped_now():
    hpe = HeadPoseEstimator(ideal=True)
    for t in (0, 200_000, 400_000, 10_000_000):
        R, p = _truth_at(t)
        est = hpe.update(t_ns=t, W_R_H_true=R, W_p_H_true=p)
        assert est.t_ns == t and not est.lost and est.converged
        np.testing.assert_array_equal(est.W_R_H, R)
        np.testing.assert_array_equal(est.W_p_H, p)
        np.testing.assert_array_equal(est.covariance, np.zeros((6, 6)))


# --------------------------------------------------------------------------- helpers


def test_rotation_helpers_round_trip_and_interpolate():
    rng = np.random.default_rng(11)
    for _ in range(50):
        w = _unit(rng) * rng.uniform(0.0, math.pi - 1e-3)
        np.testing.assert_allclose(so3_log(R=so3_exp(w=w)), w, atol=1e-9)
    w = np.array([0.0, 0.0, math.pi])
    assert abs(abs(so3_log(R=so3_exp(w=w))[2]) - math.pi) < 1e-9
    R0, R1 = so3_exp(w=[0.1, 0.2, 0.3]), so3_exp(w=[0.4, -0.2, 0.1])
    R, p = interpolate_pose(s=0.0, W_R_H0=R0, W_p_H0=[0, 0, 0], W_R_H1=R1, W_p_H1=[1, 2, 3])
    np.testing.assert_allclose(R, R0, atol=1e-12)
    R, p = interpolate_pose(s=1.0, W_R_H0=R0, W_p_H0=[0, 0, 0], W_R_H1=R1, W_p_H1=[1, 2, 3])
    np.testing.assert_allclose(R, R1, atol=1e-12)
    np.testing.assert_allclose(p, [1, 2, 3])


def test_benchmark_helper_returns_microseconds():
    us = time_estimate_us(n=50, repeats=1)
    assert math.isfinite(us) and us > 0.0
