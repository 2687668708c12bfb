"""The camera frame renderer (common/models/camera_render.py), in simulated
time: truth where the camera model says, clouds hide, seeded, the frame
counter survives JPEG."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from common import messages as M
from common.camera import CameraModel, direction_from_offset
from common.models.camera_render import (CameraRenderer, OpticalConfig,
                                         encode_jpeg, read_frame_counter, stamp_frame_counter,
                                         truth_message)
from common.models.scenario import load_scenario
from common.pointing import MountModel, MountParams

CLEAR = dict(cloud_count=0, noise_sigma=0.0)
LEVEL_EAST = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))   # heading east, level


def _dark_centroid(img, near_uv, half_px, target_lum=55.0):
    """Centroid of the target's coverage measured from the image around
    near_uv: coverage = (background - pixel) / (background - target_lum),
    the background the median of the window (linear in coverage, so the
    anti-aliased edges count as they should)."""
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(float)
    h = int(math.ceil(half_px)) + 4
    u0, v0 = int(round(near_uv[0])), int(round(near_uv[1]))
    y0, x0 = max(v0 - h, 8), max(u0 - h, 0)
    win = g[y0:v0 + h + 1, x0:u0 + h + 1]
    bg = float(np.median(np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])))
    wgt = np.clip((bg - win) / (bg - target_lum), 0, 1)
    wgt[wgt < 0.03] = 0.0
    yy, xx = np.mgrid[y0:y0 + win.shape[0], x0:x0 + win.shape[1]]
    s = wgt.sum()
    return (float((wgt * xx).sum() / s), float((wgt * yy).sum() / s)) if s > 0 else (math.nan, math.nan)


@pytest.mark.parametrize("mp", [MountParams(), MountParams(cam_az_offset_rad=0.04, cam_el_offset_rad=-0.03,
                                                           tilt_east_rad=0.01, az_offset_rad=0.4)])
@pytest.mark.parametrize("zoom", [0x0000, 0x2000, 0x3400])
@pytest.mark.parametrize("off_deg", [(0.0, 0.0), (0.35, -0.2)])
def test_truth_centroid_is_where_the_camera_model_says(mp, zoom, off_deg):
    """GIVEN a target at a known direction (an offset from the boresight
    through the mount, with or without a camera boresight offset) WHEN it is
    rendered at several zooms THEN its visible-silhouette centroid is within
    0.5 px of the camera model's pixel for that offset, the rendered dark
    blob is there too, and nothing is hidden."""
    mount = MountModel(mp)
    cam = CameraModel(640, 360)
    r = CameraRenderer(OpticalConfig(**CLEAR), cam, mount, seed=1)
    hfov = cam.hfov_rad(zoom)
    el_s, az_s = 0.45, 1.1
    # offsets as a fraction of the half-FOV, so the target stays in frame at every zoom
    ox = math.atan(math.tan(hfov / 2) * off_deg[0])
    oy = math.atan(math.tan(hfov / 2) * off_deg[1])
    rng_m = 150.0
    pos = np.asarray(direction_from_offset(az_s, el_s, ox, oy, mount)) * rng_m
    img, tr = r.render(3.0, el_s, az_s, pos, LEVEL_EAST, hfov, frame_counter=7, zoom_pos=zoom)
    u, v = cam.pixel_of_offset(ox, oy, hfov)
    assert abs(tr.target_u_px - u) < 1e-6 and abs(tr.target_v_px - v) < 1e-6
    assert abs(tr.target_offset_x_rad - ox) < 1e-9 and abs(tr.target_offset_y_rad - oy) < 1e-9
    assert math.hypot(tr.centroid_u_px - u, tr.centroid_v_px - v) <= 0.5, (tr, u, v)
    assert tr.hidden_fraction < 1e-3 and tr.in_frame
    assert 3.0 < tr.size_px and abs(tr.span_px - cam.focal_px(hfov) * 2.0 / rng_m) < 1e-9
    du, dv = _dark_centroid(img, (u, v), tr.size_px)
    assert math.hypot(du - tr.centroid_u_px, dv - tr.centroid_v_px) < 0.5


def test_a_cloud_hides_the_target_and_truth_says_so():
    """GIVEN a thick cloud puff on the target's line of sight THEN truth says
    hidden (hidden_fraction ~1, no visible centroid) and the frame shows cloud,
    not the aircraft; without the cloud the same target is visible."""
    mount = MountModel()
    pos = np.array([0.0, 200.0, 60.0])
    az_deg, el_deg = 0.0, math.degrees(math.atan2(60.0, 200.0))
    el_s, az_s = mount.direction_to_shafts(tuple(pos))
    hfov = math.radians(10.0)
    cloudy = CameraRenderer(OpticalConfig(noise_sigma=0.0, cloud_count=0, wind_deg_s=0.0,
                                          clouds=[[az_deg, el_deg, 3.0, 2.5]]), seed=2)
    img, tr = cloudy.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    assert tr.hidden_fraction > 0.99 and math.isnan(tr.centroid_u_px), tr
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert g[170:190, 300:340].min() > 180          # cloud-white where the aircraft is
    clear = CameraRenderer(OpticalConfig(noise_sigma=0.0, cloud_count=0), seed=2)
    img2, tr2 = clear.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    assert tr2.hidden_fraction < 1e-3 and cv2.cvtColor(img2, cv2.COLOR_BGR2GRAY)[170:190, 300:340].min() < 100
    # half in: a cloud edge across it hides a fraction in between
    edge = CameraRenderer(OpticalConfig(noise_sigma=0.0, cloud_count=0, wind_deg_s=0.0,
                                        clouds=[[az_deg + 1.25, el_deg, 2.0, 1.2]]), seed=2)
    _, tr3 = edge.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    assert 0.05 < tr3.hidden_fraction < 0.95, tr3.hidden_fraction


def test_the_same_seed_renders_the_same_frames():
    cfg = OpticalConfig(birds=4, second_aircraft=1, sun=True, sun_az_deg=20, sun_el_deg=20, bird_window_s=30)
    pos = np.array([30.0, 150.0, 50.0])
    el_s, az_s = MountModel().direction_to_shafts(tuple(pos))
    a = CameraRenderer(cfg, seed=11)
    b = CameraRenderer(cfg, seed=11)
    c = CameraRenderer(cfg, seed=12)
    for k in range(5):
        t = 2.0 + 0.08 * k
        ia, ta = a.render(t, el_s, az_s, pos, LEVEL_EAST, 0.5, frame_counter=k, el_rate_rad_s=0.05)
        ib, tb = b.render(t, el_s, az_s, pos, LEVEL_EAST, 0.5, frame_counter=k, el_rate_rad_s=0.05)
        ic, _ = c.render(t, el_s, az_s, pos, LEVEL_EAST, 0.5, frame_counter=k, el_rate_rad_s=0.05)
        assert np.array_equal(ia, ib) and ta == tb
        assert not np.array_equal(ia, ic)
    # a frame's randomness depends on its counter, not on what was rendered before
    d = CameraRenderer(cfg, seed=11)
    idd, _ = d.render(2.0 + 0.08 * 4, el_s, az_s, pos, LEVEL_EAST, 0.5, frame_counter=4, el_rate_rad_s=0.05)
    assert np.array_equal(idd, ia)


@pytest.mark.parametrize("counter", [0, 1, 12345, 0xABCDEF, 2 ** 24 - 1])
def test_frame_counter_survives_jpeg(counter):
    r = CameraRenderer(OpticalConfig(noise_sigma=4.0), seed=3)
    img, _ = r.render(0.0, 0.3, 0.0, (0.0, 100.0, 30.0), frame_counter=counter)
    for q in (40, 85):
        dec = cv2.imdecode(np.frombuffer(encode_jpeg(img, q), np.uint8), cv2.IMREAD_COLOR)
        assert read_frame_counter(dec) == counter
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert read_frame_counter(gray) == counter


def test_a_frame_without_a_counter_reads_none():
    assert read_frame_counter(np.full((360, 640, 3), 200, np.uint8)) is None
    assert read_frame_counter(np.zeros((4, 4, 3), np.uint8)) is None
    img = np.zeros((360, 640, 3), np.uint8)
    stamp_frame_counter(img, 99)
    img[2, 2] = 255 - img[2, 2]          # one cell flipped: the check bits catch it
    img[1:3, 1:3] = 255 - img[1:3, 1:3]
    assert read_frame_counter(img) in (None, 99)
    img[0:4, 0:4] = 255 - img[0:4, 0:4]  # whole first cell flipped
    img[0:4, 4:8] = 255 - img[0:4, 4:8]
    assert read_frame_counter(img) is None


def test_birds_and_a_second_aircraft_are_in_the_frame_and_in_the_truth():
    """GIVEN an explicit bird crossing 0.3 deg right of the target and a second
    aircraft crossing WHEN rendered mid-crossing THEN both appear in the
    truth's distractors, the bird's pixel dark in the image."""
    cfg = OpticalConfig(noise_sigma=0.0, cloud_count=0,
                        bird_list=[[1.0, 4.0, 0.3, 0.0, 0.0, 0.0, 40.0, 0.5]],
                        second_aircraft_list=[[0.0, 10.0, -0.5, 0.2, 0.1, 0.0, 400.0, 3.0]])
    r = CameraRenderer(cfg, seed=4)
    pos = np.array([0.0, 200.0, 60.0])
    el_s, az_s = MountModel().direction_to_shafts(tuple(pos))
    hfov = math.radians(8.0)
    img, tr = r.render(2.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    assert sorted(tr.distractor_kinds) == ["aircraft", "bird"]
    i = tr.distractor_kinds.index("bird")
    bu, bv = tr.distractors_uv_px[2 * i], tr.distractors_uv_px[2 * i + 1]
    assert abs(bu - (tr.target_u_px + CameraModel().focal_px(hfov) * math.tan(math.radians(0.3)))) < 3
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    assert g[int(round(bv)) - 2:int(round(bv)) + 3, int(round(bu)) - 2:int(round(bu)) + 3].min() < 100
    # after the crossing: gone
    _, tr2 = r.render(6.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    assert "bird" not in tr2.distractor_kinds


def _blur_scene():
    """A noiseless, cloudless 20 ms exposure of a target 150 m north, 40 m up, the
    gimbal on it: (camera, hfov, config, renderer, position, el shaft, az shaft)."""
    cam = CameraModel()
    hfov = math.radians(10.0)
    cfg = OpticalConfig(noise_sigma=0.0, cloud_count=0, exposure_s=0.02)
    r = CameraRenderer(cfg, seed=5)
    pos = np.array([0.0, 150.0, 40.0])
    el_s, az_s = MountModel().direction_to_shafts(tuple(pos))
    return cam, hfov, cfg, r, pos, el_s, az_s


def test_motion_blur_follows_the_gimbal_rate_and_keeps_the_centroid():
    cam, hfov, cfg, r, pos, el_s, az_s = _blur_scene()
    _, still = r.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    img, moving = r.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov, az_rate_rad_s=0.5)
    # azimuth rate 0.5 rad/s at this elevation, over 20 ms: ~ f * 0.01 * cos(el) px
    want = cam.focal_px(hfov) * 0.5 * 0.02 * math.cos(el_s)
    assert abs(moving.motion_blur_px - want) < 0.05 * want + 0.2, (moving.motion_blur_px, want)
    assert math.hypot(moving.centroid_u_px - still.centroid_u_px, moving.centroid_v_px - still.centroid_v_px) < 0.2
    du, dv = _dark_centroid(img, (still.centroid_u_px, still.centroid_v_px), still.size_px + moving.motion_blur_px)
    assert math.hypot(du - still.centroid_u_px, dv - still.centroid_v_px) < 0.6


@pytest.mark.parametrize("direction_deg", [0, 30, 60, 150])
@pytest.mark.parametrize("blur_px", [2.0, 3.0, 6.0])
def test_motion_blur_is_centred_on_the_truth_centroid_in_every_direction(direction_deg, blur_px):
    """GIVEN a target rendered without noise, still and with the gimbal
    moving so the image smears blur_px along direction_deg WHEN the blurred
    target's coverage centroid is measured in the image THEN it is where the
    still one is, to within 0.1 px (an exposure centred on the capture time:
    the blur kernel's line rasterisation sat up to 0.67 px off its centre)."""
    cam, hfov, cfg, r, pos, el_s, az_s = _blur_scene()
    rate = blur_px / (cam.focal_px(hfov) * cfg.exposure_s)     # rad/s for that smear
    a = math.radians(direction_deg)
    img0, still = r.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov)
    img, moving = r.render(1.0, el_s, az_s, pos, LEVEL_EAST, hfov,
                           az_rate_rad_s=rate * math.cos(a) / math.cos(el_s), el_rate_rad_s=rate * math.sin(a))
    assert abs(moving.motion_blur_px - blur_px) < 0.1 * blur_px
    half = still.size_px + blur_px
    u0, v0 = _dark_centroid(img0, (still.centroid_u_px, still.centroid_v_px), half)
    u1, v1 = _dark_centroid(img, (still.centroid_u_px, still.centroid_v_px), half)
    assert math.hypot(u1 - u0, v1 - v0) < 0.1, (u1 - u0, v1 - v0)


def test_truth_message_and_scenario_optical_section():
    r = CameraRenderer(OpticalConfig(**CLEAR), seed=1)
    _, tr = r.render(0.5, 0.3, 0.0, (0.0, 100.0, 30.0), frame_counter=42)
    m = truth_message(tr, 123_000, 125_000)
    back = M.SimFrame.decode(m.encode())
    assert back.frame_counter == 42 and back.t_capture_ns == 123_000 and back.t_sent_ns == 125_000
    sc = load_scenario("circle", ["optical.birds=3", "optical.width_px=320", "optical.height_px=180"])
    assert sc.optical.birds == 3 and sc.optical.camera().width_px == 320
    with pytest.raises(ValueError, match=r"optical\.fps"):
        load_scenario("circle", ["optical.fps=0"])
    with pytest.raises(ValueError, match=r"clouds\[0\]"):
        load_scenario("circle", ["optical.clouds=[[1, 2]]"])


def test_sim_truth_carries_the_true_attitude():
    """sim/truth gains the true attitude quaternion (body -> NED, as
    radio/attitude carries the measured one): the trajectory's, unit norm,
    and it turns with the circling target."""
    from common.models.beacon_frames import BeaconSim
    sc = load_scenario("circle")
    sim = BeaconSim(sc, 0, 230400)
    traj = sc.make_trajectory()
    qs = []
    for t in (1.0, 5.0, 9.0):
        m = sim.truth(t)
        assert np.allclose(m.quat_wxyz, np.asarray(traj.attitude_quat(t)).reshape(4), atol=1e-12)
        assert abs(np.linalg.norm(m.quat_wxyz) - 1.0) < 1e-9
        back = M.TruthState.decode(m.encode())
        assert np.allclose(back.quat_wxyz, m.quat_wxyz)
        qs.append(np.asarray(m.quat_wxyz))
    assert abs(float(qs[0] @ qs[2])) < 0.999          # the heading changed


def test_degenerate_inputs_render_a_frame_not_a_crash():
    """A target at the pivot, right in front of the lens, behind the camera,
    or a NaN attitude: a frame (sky only) and truth saying nothing visible."""
    r = CameraRenderer(OpticalConfig(**CLEAR), seed=1)
    for pos, q in [((0.0, 0.0, 0.0), LEVEL_EAST), ((0.0, 0.05, 0.0), LEVEL_EAST),
                   ((0.0, -100.0, 0.0), LEVEL_EAST), ((0.0, 100.0, 10.0), (math.nan, 0.0, 0.0, 0.0))]:
        img, tr = r.render(0.0, 0.0, 0.0, pos, q, math.radians(30.0))
        assert img.shape == (360, 640, 3)
        assert math.isnan(tr.centroid_u_px) and tr.area_px == 0.0
