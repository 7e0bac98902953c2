"""People tracking: the paper's image-motion equations, Kalman filter, association, life cycle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from augmap.errors import InputError
from augmap.geometry import Pose2
from augmap.nav.tracking import (
    PeopleTracker,
    TrackerConfig,
    detections_to_map,
    image_motion,
    image_motion_to_map,
    process_noise,
    transition,
)


def test_image_motion_paper_equations() -> None:
    # 58.3 px at fx = 583 px and 2 m depth is 0.2 m; over 0.1 s that is 2 m/s
    m = image_motion([[378.3, 240.0]], [[320.0, 240.0]], 2.0, 583.0, 583.0, 0.1)
    assert m.dx_px[0] == pytest.approx(58.3)
    assert m.x_s[0] == pytest.approx(0.2)
    assert m.y_s[0] == 0.0
    assert m.d_s[0] == pytest.approx(0.2)
    assert m.v_s[0] == pytest.approx(2.0)
    m2 = image_motion(
        [[330.0, 250.0], [300.0, 200.0]],
        [[320.0, 240.0], [320.0, 240.0]],
        [3.0, 1.5],
        600.0,
        500.0,
        0.5,
    )
    np.testing.assert_allclose(m2.x_s, [10 / 600 * 3, -20 / 600 * 1.5])
    np.testing.assert_allclose(m2.y_s, [10 / 500 * 3, -40 / 500 * 1.5])
    np.testing.assert_allclose(m2.v_s, np.hypot(m2.x_s, m2.y_s) / 0.5)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"dt": 0.0}, "dt must be > 0"),
        ({"fx": -1.0}, "focal lengths"),
        ({"depth_m": 0.0}, "depth must be finite and > 0"),
        ({"centre_a": [[1.0, 2.0, 3.0]]}, "centre_a must be (N, 2)"),
        ({"centre_b": [[1.0, 2.0], [3.0, 4.0]]}, "differ in shape"),
        ({"centre_a": [[np.nan, 2.0]]}, "non-finite"),
    ],
)
def test_image_motion_bad_input(kwargs: dict[str, object], words: str) -> None:
    args: dict[str, object] = {
        "centre_a": [[1.0, 2.0]],
        "centre_b": [[0.0, 2.0]],
        "depth_m": 2.0,
        "fx": 500.0,
        "fy": 500.0,
        "dt": 0.1,
    }
    args.update(kwargs)
    with pytest.raises(InputError) as e:
        image_motion(**args)  # type: ignore[arg-type]
    assert words in str(e.value)


def test_lateral_image_motion_matches_pinhole_map_motion() -> None:
    cam = Pose2(1.0, 2.0, math.radians(30))
    fx, cx = 583.0, 320.0
    # a person walks 0.3 m to the camera's left at 2.5 m depth during 0.2 s
    body_b, body_a = np.array([[2.5, 0.0]]), np.array([[2.5, 0.3]])
    u_b = cx - body_b[:, 1] / body_b[:, 0] * fx
    u_a = cx - body_a[:, 1] / body_a[:, 0] * fx
    ca = np.stack([u_a, [240.0]], axis=1)
    cb = np.stack([u_b, [240.0]], axis=1)
    np.testing.assert_allclose(detections_to_map(ca, 2.5, fx, cx, cam), cam.apply(body_a))
    m = image_motion(ca, cb, 2.5, fx, fx, 0.2)
    v = image_motion_to_map(m, 2.5, 2.5, cam.yaw, 0.2)
    truth = (cam.apply(body_a) - cam.apply(body_b)) / 0.2
    np.testing.assert_allclose(v, truth, atol=1e-9)
    # walking away along the optical axis shows up through the depth change
    v2 = image_motion_to_map(image_motion(ca, ca, 3.0, fx, fx, 0.5), 3.0, 2.5, cam.yaw, 0.5)
    np.testing.assert_allclose(v2[0], [math.cos(cam.yaw), math.sin(cam.yaw)])


def test_kalman_matches_filterpy() -> None:
    from filterpy.kalman import KalmanFilter

    cfg = TrackerConfig(confirm_hits=1)
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.05, 0.2, 30))
    truth = np.stack([0.5 + 0.8 * times, -1.0 + 0.3 * times], axis=1)
    z = truth + rng.normal(0, cfg.pos_std, truth.shape)
    tracker = PeopleTracker(cfg)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([z[0, 0], z[0, 1], 0.0, 0.0])
    kf.P = np.diag([cfg.pos_std**2] * 2 + [cfg.init_vel_std**2] * 2)
    kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    kf.R = np.eye(2) * cfg.pos_std**2
    tracker.update(float(times[0]), z[:1])
    for k in range(1, len(times)):
        dt = times[k] - times[k - 1]
        kf.F = transition(dt)
        kf.Q = process_noise(dt, cfg.accel_noise)
        kf.predict()
        kf.update(z[k])
        (tr,) = tracker.update(float(times[k]), z[k : k + 1])
        np.testing.assert_allclose(tr.x, kf.x, atol=1e-9)
        np.testing.assert_allclose(tr.P, kf.P, atol=1e-9)


def test_prediction_one_second_ahead_is_consistent() -> None:
    """Walkers that follow the filter's own motion model: the 1 s prediction error matches the
    predicted covariance (mean NEES ~ 2, the chi-square mean for 2 dof)."""
    cfg = TrackerConfig()
    rng = np.random.default_rng(5)
    F, Q = transition(0.1), process_noise(0.1, cfg.accel_noise)
    nees = []
    errors = []
    for _ in range(150):
        x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-1.0, 1.0, 2)])
        tracker = PeopleTracker(cfg)
        for k in range(30):  # 3 s at 10 Hz
            tracker.update(0.1 * k, (x[:2] + rng.normal(0, cfg.pos_std, 2))[None])
            if k < 29:
                x = F @ x + rng.multivariate_normal(np.zeros(4), Q)
        tr = max(tracker.confirmed(), key=lambda tr: tr.hits)
        assert tr.hits >= 25
        mean, cov = tr.predict(1.0)
        for _ in range(10):
            x = F @ x + rng.multivariate_normal(np.zeros(4), Q)
        e = x[:2] - mean
        errors.append(float(np.hypot(*e)))
        nees.append(float(e @ np.linalg.solve(cov, e)))
    assert 1.4 < np.mean(nees) < 2.7
    assert np.median(errors) < 0.8


def test_constant_velocity_walkers_are_predicted_closely() -> None:
    cfg = TrackerConfig()
    rng = np.random.default_rng(6)
    errors = []
    for _ in range(40):
        v = rng.uniform(-1.2, 1.2, 2)
        p0 = rng.uniform(-3, 3, 2)
        tracker = PeopleTracker(cfg)
        for k in range(20):  # 2 s at 10 Hz
            t = 0.1 * k
            tracker.update(t, (p0 + v * t + rng.normal(0, cfg.pos_std, 2))[None])
        tr = max(tracker.confirmed(), key=lambda tr: tr.hits)
        mean, cov = tr.predict(1.0)
        e = p0 + v * (tr.t + 1.0) - mean
        errors.append(float(np.hypot(*e)))
        assert float(e @ np.linalg.solve(cov, e)) < 13.8  # inside the 99.9% ellipse
    assert np.median(errors) < 0.35


def test_velocity_measurements_speed_up_convergence() -> None:
    cfg = TrackerConfig()
    v = np.array([1.0, -0.5])
    a, b = PeopleTracker(cfg), PeopleTracker(cfg)
    for k in range(3):
        t = 0.1 * k
        p = (np.array([1.0, 1.0]) + v * t)[None]
        a.update(t, p)
        b.update(t, p, velocities=v[None])
    ta, tb = a.confirmed()[0], b.confirmed()[0]
    assert np.linalg.norm(tb.velocity - v) < np.linalg.norm(ta.velocity - v)
    assert np.linalg.norm(tb.velocity - v) < 0.05


def test_two_people_crossing_keep_their_ids() -> None:
    tracker = PeopleTracker()
    rng = np.random.default_rng(2)
    ids_a, ids_b = set(), set()
    for k in range(40):
        t = 0.1 * k
        pa = np.array([-2.0 + 1.0 * t, 0.0])
        pb = np.array([2.0 - 1.0 * t, 0.3])
        dets = np.stack([pa, pb]) + rng.normal(0, 0.03, (2, 2))
        if k % 2:
            dets = dets[::-1]  # detector order means nothing
        for tr in tracker.update(t, dets):
            if k > 2:
                (ids_a if tr.x[2] > 0 else ids_b).add(tr.id)
    assert len(ids_a) == 1
    assert len(ids_b) == 1
    assert ids_a != ids_b


def test_birth_confirmation_death_and_clutter() -> None:
    cfg = TrackerConfig(confirm_hits=3, max_misses=2, max_age_s=10.0)
    tracker = PeopleTracker(cfg)
    assert tracker.update(0.0, [[0.0, 0.0]]) == []
    assert tracker.update(0.1, [[0.1, 0.0], [5.0, 5.0]]) == []  # person + one clutter hit
    assert len(tracker.tracks) == 2
    confirmed = tracker.update(0.2, [[0.2, 0.0]])
    assert len(confirmed) == 1
    assert len(tracker.tracks) == 1  # the clutter track died at its first miss
    pid = confirmed[0].id
    for k in range(3, 5):
        assert [tr.id for tr in tracker.update(0.1 * k, np.zeros((0, 2)))] == [pid]  # coasting
    assert tracker.update(0.5, np.zeros((0, 2))) == []  # third miss: gone
    assert tracker.tracks == []
    # a new person gets a new id
    tracker.update(0.6, [[1.0, 1.0]])
    assert tracker.tracks[0].id != pid


def test_track_dies_after_max_age() -> None:
    tracker = PeopleTracker(TrackerConfig(confirm_hits=1, max_misses=100, max_age_s=0.5))
    tracker.update(0.0, [[0.0, 0.0]])
    assert len(tracker.update(0.4, np.zeros((0, 2)))) == 1
    assert tracker.update(0.6, np.zeros((0, 2))) == []


def test_gate_rejects_far_detections() -> None:
    tracker = PeopleTracker(TrackerConfig(confirm_hits=1))
    tracker.update(0.0, [[0.0, 0.0]])
    tracker.update(0.1, [[0.05, 0.0]])
    tracker.update(0.2, [[4.0, 0.0]])  # a jump of 4 m in 0.1 s is someone else
    assert len(tracker.tracks) == 2
    assert {tr.misses for tr in tracker.tracks} == {0, 1}


def test_predictions_grow_uncertain_with_horizon() -> None:
    tracker = PeopleTracker(TrackerConfig(confirm_hits=1))
    for k in range(10):
        tracker.update(0.1 * k, [[0.5 * 0.1 * k, 0.0]])
    ((tid, means, covs),) = tracker.predictions(horizon=1.0, steps=4)
    assert tid == tracker.tracks[0].id
    assert means.shape == (5, 2)
    assert means[-1, 0] == pytest.approx(0.45 + 0.5, abs=0.1)
    traces = np.trace(covs, axis1=1, axis2=2)
    assert (np.diff(traces) > 0).all()
    ((_, later, _),) = tracker.predictions(horizon=1.0, steps=4, t=1.4)
    assert later[0, 0] > means[0, 0]


def test_tracker_bad_input() -> None:
    tracker = PeopleTracker()
    tracker.update(1.0, [[0.0, 0.0]])
    with pytest.raises(InputError, match="time went backwards"):
        tracker.update(0.5, [[0.0, 0.0]])
    with pytest.raises(InputError, match="non-finite"):
        tracker.update(2.0, [[np.inf, 0.0]])
    with pytest.raises(InputError, match="do not match"):
        tracker.update(2.0, [[0.0, 0.0]], velocities=[[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(InputError, match=r"TrackerConfig.pos_std"):
        TrackerConfig(pos_std=0.0)
