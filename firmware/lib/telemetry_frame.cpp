#include "telemetry_frame.h"

#include <cmath>

#include "crc16.h"

namespace tfw {
namespace beacon {

size_t encode_v1(const V1Body& body, uint8_t* out, size_t cap) {
  V1Frame f;
  f.body = body;
  return seal_frame(f, kSync0, kSync1V1, out, cap);
}

size_t encode_v2(const V2Body& body, uint8_t* out, size_t cap) {
  V2Frame f;
  f.body = body;
  f.body.length = kV2Length;
  f.body.version = kV2Version;
  return seal_frame(f, kSync0, kSync1V2, out, cap);
}

void quantize_quat(const Quat& q, int16_t* xyz) {
  double w = q.w, x = q.x, y = q.y, z = q.z;
  const double n = std::sqrt(w * w + x * x + y * y + z * z);
  if (!(n > 1e-9) || !std::isfinite(n)) {
    xyz[0] = xyz[1] = xyz[2] = 0;  // identity
    return;
  }
  const double s = (w < 0.0 ? -1.0 : 1.0) / n;
  xyz[0] = clamp_i16(round_sat(x * s * kQuatScale));
  xyz[1] = clamp_i16(round_sat(y * s * kQuatScale));
  xyz[2] = clamp_i16(round_sat(z * s * kQuatScale));
}

uint16_t hdop_x100_of(const NavPvt& pvt) {
  if (pvt.hdop_x100 != 0) return pvt.hdop_x100;
  // HDOP ~ hAcc / 3 m  ->  HDOP*100 = hAcc_mm / 30
  return clamp_u16(div_round(static_cast<int64_t>(pvt.h_acc_mm), 30));
}

// HDOP scaled by `per_unit` (2 for v1, 10 for v2), rounded once: from the
// receiver's HDOP when it has one, else straight from hAcc (no double rounding).
static int64_t hdop_scaled(const NavPvt& pvt, int64_t per_unit) {
  if (pvt.hdop_x100 != 0) return div_round(static_cast<int64_t>(pvt.hdop_x100) * per_unit, 100);
  return div_round(static_cast<int64_t>(pvt.h_acc_mm) * per_unit, 3000);
}

V1Body make_v1(uint16_t frame_id, uint32_t timestamp_ms, const NavPvt& pvt, const Quat& q,
               bool gps_fresh) {
  V1Body b{};
  b.frame_id = frame_id;
  b.timestamp_ms = timestamp_ms;
  b.lat_deg7 = pvt.lat_deg7;
  b.lon_deg7 = pvt.lon_deg7;
  b.alt_cm = static_cast<int16_t>(
      clamp_i32(div_round(pvt.height_msl_mm, 10), kAltSaturatedLowCm, kAltSaturatedHighCm));
  b.vel_n_cms = clamp_i16(div_round(pvt.vel_n_mms, 10));
  b.vel_e_cms = clamp_i16(div_round(pvt.vel_e_mms, 10));
  b.vel_d_cms = clamp_i16(div_round(pvt.vel_d_mms, 10));
  int16_t qxyz[3];
  quantize_quat(q, qxyz);
  b.quat_x = qxyz[0];
  b.quat_y = qxyz[1];
  b.quat_z = qxyz[2];
  const int64_t hdop_x2 = hdop_scaled(pvt, 2);
  b.gps_fix = static_cast<uint8_t>(((pvt.fix_type & 0x0Fu) << 4) |
                                   static_cast<uint8_t>(clamp_i32(hdop_x2, 0, 15)));
  b.gps_fresh = gps_fresh ? 1 : 0;
  return b;
}

V2Body make_v2(uint16_t beacon_id, uint16_t frame_id, uint32_t timestamp_ms,
               const NavPvt& pvt, const Quat& q, bool gps_fresh) {
  V2Body b{};
  b.length = kV2Length;
  b.version = kV2Version;
  b.beacon_id = beacon_id;
  b.frame_id = frame_id;
  b.timestamp_ms = timestamp_ms;
  b.itow_ms = pvt.itow_ms;
  b.lat_deg7 = pvt.lat_deg7;
  b.lon_deg7 = pvt.lon_deg7;
  b.height_hae_mm = pvt.height_hae_mm;
  b.height_msl_mm = pvt.height_msl_mm;
  b.vel_n_cms = clamp_i16(div_round(pvt.vel_n_mms, 10));
  b.vel_e_cms = clamp_i16(div_round(pvt.vel_e_mms, 10));
  b.vel_d_cms = clamp_i16(div_round(pvt.vel_d_mms, 10));
  b.h_acc_mm = clamp_u16(pvt.h_acc_mm);
  b.v_acc_mm = clamp_u16(pvt.v_acc_mm);
  b.s_acc_mms = clamp_u16(pvt.s_acc_mms);
  int16_t qxyz[3];
  quantize_quat(q, qxyz);
  b.quat_x = qxyz[0];
  b.quat_y = qxyz[1];
  b.quat_z = qxyz[2];
  b.fix_type = pvt.fix_type;
  b.flags = static_cast<uint8_t>((pvt.gnss_fix_ok ? kV2FlagGnssFixOk : 0) |
                                 (gps_fresh ? kV2FlagGpsFresh : 0));
  b.hdop_x10 = clamp_u8(hdop_scaled(pvt, 10));
  b.num_sv = pvt.num_sv;
  return b;
}

}  // namespace beacon
}  // namespace tfw
