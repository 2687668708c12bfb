"""The camera model (common/camera.py) and the camera's boresight offset in
the mount model: pinhole projection, composition through the mount as
rotations, pointing aims the camera, the zoom's FOV over time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common import messages as M
from common.camera import (DEFAULT_CAMERA, CameraModel, camera_from_enu, direction_from_offset,
                           hfov_at_ns, offset_of_direction, zoom_pos_at_ns)
from common.pointing import MountModel, MountParams, PointingLaw, PointingParams, TrackSample
from common.pointing.mount import wrap_pi

MOUNTS = [
    MountParams(),
    MountParams(cam_az_offset_rad=0.03, cam_el_offset_rad=-0.02),
    MountParams(az_offset_rad=0.7, el_offset_rad=0.01, tilt_east_rad=0.02, tilt_north_rad=-0.015,
                az_sign=-1, el_scale=1.01, cam_az_offset_rad=-0.05, cam_el_offset_rad=0.04),
]


def _angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))


def test_pinhole_edges_and_centre():
    """GIVEN a 640x360 camera at 60 deg HFOV WHEN a direction at half the FOV
    is projected THEN it lands on the image edge (pixel edge at -0.5 / W-0.5);
    the boresight lands on the centre; the vertical FOV follows the aspect."""
    cam = CameraModel(640, 360)
    h = math.radians(60.0)
    u, v = cam.pixel_of_offset(0.0, 0.0, h)
    assert (u, v) == (319.5, 179.5)
    u, _ = cam.pixel_of_offset(h / 2, 0.0, h)
    assert abs(u - (319.5 + 320.0)) < 1e-9
    vf = cam.vfov_for_hfov(h)
    _, v = cam.pixel_of_offset(0.0, vf / 2, h)        # up = smaller row
    assert abs(v - (179.5 - 180.0)) < 1e-9
    assert abs(math.tan(vf / 2) / math.tan(h / 2) - 360 / 640) < 1e-12
    # not small-angle: 20 deg right at 60 deg HFOV is tan-spaced, not linear
    u20, _ = cam.pixel_of_offset(math.radians(20), 0.0, h)
    assert abs((u20 - 319.5) - 320 * math.tan(math.radians(20)) / math.tan(h / 2)) < 1e-9
    assert abs((u20 - 319.5) - 320 * 20 / 30) > 5


@given(u=st.floats(-0.5, 639.5), v=st.floats(-0.5, 359.5), zoom=st.integers(0, 0x4000))
@settings(max_examples=200, deadline=None)
def test_pixel_offset_round_trip(u, v, zoom):
    cam = DEFAULT_CAMERA
    h = cam.hfov_rad(zoom)
    ox, oy = cam.offset_of_pixel(u, v, h)
    u2, v2 = cam.pixel_of_offset(ox, oy, h)
    assert abs(u2 - u) < 1e-7 and abs(v2 - v) < 1e-7
    assert cam.in_frame(u, v)


def test_fov_from_the_zoom_table():
    cam = DEFAULT_CAMERA
    assert abs(math.degrees(cam.hfov_rad(0)) - 60.0) < 1e-9
    assert abs(math.degrees(cam.hfov_rad(0x4000)) - 3.31) < 1e-9
    assert cam.hfov_rad(0x2000) < cam.hfov_rad(0x1000)
    assert abs(cam.zoom_pos_for_hfov(cam.hfov_rad(0x2345)) - 0x2345) < 1e-6


@pytest.mark.parametrize("mp", MOUNTS)
@given(el=st.floats(-0.3, 1.2), az=st.floats(-3.0, 3.0),
       ox=st.floats(-0.5, 0.5), oy=st.floats(-0.3, 0.3))
@settings(max_examples=100, deadline=None)
def test_direction_offset_round_trip(mp, el, az, ox, oy):
    """offset_of_direction inverts direction_from_offset through any mount."""
    m = MountModel(mp)
    d = direction_from_offset(az, el, ox, oy, m)
    assert abs(np.linalg.norm(d) - 1.0) < 1e-12
    ox2, oy2 = offset_of_direction(az, el, d, m)
    assert abs(ox2 - ox) < 1e-9 and abs(oy2 - oy) < 1e-9
    # zero offset = the camera boresight = shafts_to_direction
    b = direction_from_offset(az, el, 0.0, 0.0, m)
    assert _angle(b, m.shafts_to_direction(el, az)) < 1e-12


def test_offsets_compose_as_rotations_not_angles():
    """GIVEN the camera looking up at 60 deg elevation WHEN a target is 5 deg
    right in the image THEN its azimuth differs from the boresight's by
    atan(tan 5deg / cos 60deg)-ish, not 5 deg: x is across the image, not azimuth."""
    m = MountModel()
    el = math.radians(60.0)
    d = direction_from_offset(0.0, el, math.radians(5.0), 0.0, m)
    az = math.atan2(d[0], d[1])
    assert abs(az - math.atan(math.tan(math.radians(5.0)) / math.cos(el))) < 1e-12
    assert math.degrees(az) > 9.9
    # the angle from the boresight is the offset itself (one axis)
    assert abs(_angle(d, m.shafts_to_direction(el, 0.0)) - math.radians(5.0)) < 1e-12


def test_camera_axes_right_handed_and_offset_direction():
    m = MountModel(MountParams(cam_az_offset_rad=0.05, cam_el_offset_rad=0.02))
    r, u, f = (np.asarray(a) for a in m.camera_axes(0.3, 1.0))
    assert np.allclose(np.cross(r, f), u, atol=1e-12)
    assert np.allclose([r @ r, u @ u, f @ f, r @ u, r @ f, u @ f], [1, 1, 1, 0, 0, 0], atol=1e-12)
    # the camera looks right of and above the gimbal axis
    g = MountModel().shafts_to_direction(0.3, 1.0)
    x, y, _ = camera_from_enu(1.0, 0.3, g, m)          # the gimbal axis seen by the camera
    assert x < 0 and y < 0                               # ... is left of and below its centre


@pytest.mark.parametrize("mp", MOUNTS)
def test_pointing_aims_the_camera(mp):
    """GIVEN a mount with a camera boresight offset WHEN the pointing law
    settles on a fixed target THEN the camera's boresight (not the gimbal
    axis) is on it, through the camera model's offset: (0, 0) at the shafts."""
    m = MountModel(mp)
    law = PointingLaw(PointingParams(), m)
    tgt = (120.0, 250.0, 80.0)
    sp = None
    for i in range(2000):                        # 10 s at 200 Hz
        t = i * 0.005
        sp = law.on_track(TrackSample(i, t, tgt, (0.0, 0.0, 0.0), "tracking"), t)
    ox, oy = offset_of_direction(sp.az_shaft_rad, sp.el_shaft_rad, tgt, m)
    assert abs(ox) < 1e-6 and abs(oy) < 1e-6, (ox, oy)
    el, az = m.direction_to_shafts(tgt)
    assert abs(sp.el_shaft_rad - el) < 1e-6 and abs(wrap_pi(sp.az_shaft_rad - az)) < 1e-6
    if mp.cam_az_offset_rad:
        # the gimbal axis is NOT on the target by about the offset
        g = MountModel(MountParams(**{**mp.__dict__, "cam_az_offset_rad": 0.0, "cam_el_offset_rad": 0.0}))
        miss = _angle(g.shafts_to_direction(sp.el_shaft_rad, sp.az_shaft_rad), tgt)
        assert miss > 0.5 * math.hypot(mp.cam_az_offset_rad, mp.cam_el_offset_rad)


def test_mount_without_camera_offset_is_unchanged():
    """Offsets 0: direction_to_shafts is the plain gimbal chain, bit for bit."""
    m = MountModel(MountParams(az_offset_rad=0.3, tilt_east_rad=0.01))
    for d in [(1.0, 2.0, 0.5), (-3.0, 0.1, 2.0), (0.2, -1.0, -0.1)]:
        bx, by, bz = m.enu_to_base(d)
        want = m.base_to_shafts(math.atan2(bz, math.hypot(bx, by)), math.atan2(bx, by))
        assert m.direction_to_shafts(d) == want


def test_camera_offset_out_of_range_is_refused():
    with pytest.raises(ValueError, match="cam_az_offset_rad"):
        MountParams(cam_az_offset_rad=0.5)


def test_zoom_pos_and_fov_at_any_time_from_zoom_state():
    """GIVEN a zoom/state describing a move 0x1000 -> 0x3000 between t0 and t1
    THEN the position is linear in time within it and clamped outside; the
    FOV follows the table; a state without a move gives its estimate."""
    t0, t1 = 1_000_000_000, 2_000_000_000
    s = M.ZoomState(zoom_cmd_pos=0x3000, move_from_pos=0x1000, t_cmd_ns=t0 - 50_000_000,
                    move_t_start_ns=t0, move_t_end_ns=t1)
    assert zoom_pos_at_ns(s, t0 - 10) == 0x1000
    assert zoom_pos_at_ns(s, (t0 + t1) // 2) == 0x2000
    assert zoom_pos_at_ns(s, t1 + 10) == 0x3000
    assert abs(hfov_at_ns(s, t1 + 1) - DEFAULT_CAMERA.hfov_rad(0x3000)) < 1e-15
    assert zoom_pos_at_ns(M.ZoomState(zoom_est_pos=1234.0), 5) == 1234.0
    assert math.isnan(hfov_at_ns(M.ZoomState(), 5))


def test_zoom_motion_matches_the_lens_model():
    cam = DEFAULT_CAMERA
    z = cam.zoom_motion(0, 10.0)
    t_end = z.command(10.0, 0x4000)
    assert abs(t_end - 10.0 - (cam.lens.start_delay_s + cam.lens.full_travel_s)) < 1e-9
    assert z.position_at(10.0 + cam.lens.start_delay_s + cam.lens.full_travel_s / 2) == 0x2000


def test_bad_image_size_is_refused():
    with pytest.raises(ValueError, match="width_px"):
        CameraModel(width_px=0)


def test_zoom_state_move_to_a_resynchronised_position_and_older_payloads():
    """A move re-synchronised to the reported position ends there, not at the
    commanded one; a zoom/state or sim/truth written before the new fields
    existed (an older flight log) still decodes, with their defaults."""
    s = M.ZoomState(zoom_cmd_pos=0x3000, move_from_pos=0x2200, move_to_pos=0x2200,
                    move_t_start_ns=10, move_t_end_ns=10)
    assert zoom_pos_at_ns(s, 50) == 0x2200
    import msgpack
    full = msgpack.unpackb(M.ZoomState(zoom_cmd_pos=5, fov_h_rad=0.5).encode(), raw=False)
    old = {k: v for k, v in full.items() if k not in M.ZoomState.ADDED_FIELDS}
    back = M.ZoomState.decode(msgpack.packb(old, use_bin_type=True))
    assert back.zoom_cmd_pos == 5 and back.move_to_pos == -1 and math.isnan(back.zoom_est_pos)
    full = msgpack.unpackb(M.TruthState(pos_enu_m=(1.0, 2.0, 3.0)).encode(), raw=False)
    del full["quat_wxyz"]
    t = M.TruthState.decode(msgpack.packb(full, use_bin_type=True))
    assert t.pos_enu_m == (1.0, 2.0, 3.0) and t.quat_wxyz == [1.0, 0.0, 0.0, 0.0]
