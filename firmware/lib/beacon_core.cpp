#include "beacon_core.h"

#include <cmath>

namespace tfw {
namespace beacon {

double pressure_altitude_m(double pressure_pa) {
  if (!(pressure_pa > 0.0) || !std::isfinite(pressure_pa)) return NAN;
  return 44330.77 * (1.0 - std::pow(pressure_pa / 101325.0, 0.190263));
}

ekf::GpsResult BeaconCore::on_gps(const NavPvt& pvt) {
  last_pvt_ = pvt;
  fresh_pending_ = true;
  const bool valid = (pvt.fix_type == 3 || pvt.fix_type == 4) && pvt.gnss_fix_ok;
  if (!valid) return ekf::GpsResult::RejectedInvalid;
  const geo::Geodetic g{pvt.lat_deg7 * 1e-7 * geo::kDegToRad, pvt.lon_deg7 * 1e-7 * geo::kDegToRad,
                        pvt.height_hae_mm * 1e-3};
  if (!ned_.has_origin()) ned_.set_origin(g);
  const geo::Vec3d p = ned_.geodetic_to_ned(g);
  const double pos[3] = {p.x, p.y, p.z};
  const double vel[3] = {pvt.vel_n_mms * 1e-3, pvt.vel_e_mms * 1e-3, pvt.vel_d_mms * 1e-3};
  return ekf_.update_gps(pos, vel, pvt.h_acc_mm * 1e-3, pvt.s_acc_mms * 1e-3);
}

ekf::BaroResult BeaconCore::on_baro(double pressure_pa) {
  return ekf_.update_baro(pressure_altitude_m(pressure_pa));
}

size_t BeaconCore::on_imu(uint32_t now_ms, const Quat& q, const float accel[3], float dt_s,
                          uint8_t* out, size_t cap) {
  const double qd[4] = {q.w, q.x, q.y, q.z};
  const double fd[3] = {accel[0], accel[1], accel[2]};
  ekf_.predict(qd, fd, dt_s);

  const bool due = cfg_.frame_interval_ms == 0 || !have_frame_time_ ||
                   static_cast<uint32_t>(now_ms - last_frame_ms_) >= cfg_.frame_interval_ms;
  if (!due) return 0;
  size_t n = 0;
  if (cfg_.frame_version == 1) {
    n = encode_v1(make_v1(frame_id_, now_ms, last_pvt_, q, fresh_pending_), out, cap);
  } else {
    n = encode_v2(make_v2(cfg_.beacon_id, frame_id_, now_ms, last_pvt_, q, fresh_pending_), out,
                  cap);
  }
  if (n == 0) return 0;
  // Keep the cadence (last + interval) unless we fell more than one interval behind.
  if (cfg_.frame_interval_ms != 0 && have_frame_time_ &&
      static_cast<uint32_t>(now_ms - last_frame_ms_) < 2u * cfg_.frame_interval_ms) {
    last_frame_ms_ += cfg_.frame_interval_ms;
  } else {
    last_frame_ms_ = now_ms;
  }
  have_frame_time_ = true;
  fresh_pending_ = false;
  ++frame_id_;
  ++frames_sent_;
  return n;
}

}  // namespace beacon
}  // namespace tfw
