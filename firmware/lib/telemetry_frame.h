// Beacon telemetry frames v1 (34 bytes) and v2 (56 bytes): encoder.
// Byte layouts: docs/wire/beacon-frames.md (byte-exact; this file mirrors
// its tables). Python twin: common/codec/beacon.py.
//
//   v1  AA 55 | frame_id u16 | timestamp_ms u32 | lat_deg7 i32 | lon_deg7 i32 |
//       alt_cm i16 | vel_n/e/d_cms i16 x3 | quat_x/y/z i16 x3 | gps_fix u8 |
//       gps_fresh u8 | crc16 u16 (over wire bytes 2..31)
//   v2  AA 56 | length u8 (=51) | version u8 (=2) | beacon_id u16 | frame_id u16 |
//       timestamp_ms u32 | itow_ms u32 | lat_deg7 i32 | lon_deg7 i32 |
//       height_hae_mm i32 | height_msl_mm i32 | vel_n/e/d_cms i16 x3 |
//       h_acc_mm u16 | v_acc_mm u16 | s_acc_mms u16 | quat_x/y/z i16 x3 |
//       fix_type u8 | flags u8 | hdop_x10 u8 | num_sv u8 | crc16 u16
//       (CRC over wire bytes 2 .. 2+1+length-1: the length byte included)
//
// All multi-byte fields little-endian. Two layers:
//  - encode_v1 / encode_v2 take the wire structs (integers in wire units) and
//    add sync + CRC; nothing is rounded there.
//  - make_v1 / make_v2 quantise a u-blox NAV-PVT solution (already integers:
//    deg*1e7, mm, mm/s) and a unit quaternion into the wire structs, with the
//    clamping rules of the document (rounding half away from zero).
#pragma once

#include <cstddef>
#include <cstdint>

#include "wire.h"

namespace tfw {
namespace beacon {

constexpr uint8_t kSync0 = 0xAA;
constexpr uint8_t kSync1V1 = 0x55;
constexpr uint8_t kSync1V2 = 0x56;
constexpr size_t kV1FrameSize = 34;
constexpr size_t kV2FrameSize = 56;
constexpr uint8_t kV2Length = 51;  // bytes from offset 3 up to the CRC
constexpr uint8_t kV2Version = 2;
// v1 altitude clamp: the int16 extremes, as the original clamps; only
// +32767 and -32768 mean "saturated" (-327.67 m is a real reading).
constexpr int16_t kAltSaturatedHighCm = 32767;
constexpr int16_t kAltSaturatedLowCm = -32768;
constexpr double kQuatScale = 32767.0;  // the quantisation runs in double
constexpr uint8_t kV2FlagGnssFixOk = 0x01;
constexpr uint8_t kV2FlagGpsFresh = 0x02;

struct TFW_PACKED V1Body {  // wire bytes 2..31, covered by the CRC
  uint16_t frame_id;
  uint32_t timestamp_ms;
  int32_t lat_deg7;
  int32_t lon_deg7;
  int16_t alt_cm;
  int16_t vel_n_cms;
  int16_t vel_e_cms;
  int16_t vel_d_cms;
  int16_t quat_x;
  int16_t quat_y;
  int16_t quat_z;
  uint8_t gps_fix;    // bits 7..4 fix type, bits 3..0 HDOP*2 clamped 0..15
  uint8_t gps_fresh;  // 1 = new GPS fix in this frame
};

struct TFW_PACKED V1Frame {
  uint8_t sync[2];
  V1Body body;
  uint16_t crc16;
};

static_assert(sizeof(V1Body) == 30, "v1 body is 30 bytes");
static_assert(sizeof(V1Frame) == kV1FrameSize, "v1 frame is 34 bytes");
static_assert(offsetof(V1Frame, body) + offsetof(V1Body, alt_cm) == 16, "v1 alt_cm at 16");
static_assert(offsetof(V1Frame, body) + offsetof(V1Body, gps_fix) == 30, "v1 gps_fix at 30");
static_assert(offsetof(V1Frame, crc16) == 32, "v1 crc at 32");

struct TFW_PACKED V2Body {  // wire bytes 2..53, covered by the CRC
  uint8_t length;   // 51
  uint8_t version;  // 2
  uint16_t beacon_id;
  uint16_t frame_id;
  uint32_t timestamp_ms;
  uint32_t itow_ms;
  int32_t lat_deg7;
  int32_t lon_deg7;
  int32_t height_hae_mm;
  int32_t height_msl_mm;
  int16_t vel_n_cms;
  int16_t vel_e_cms;
  int16_t vel_d_cms;
  uint16_t h_acc_mm;
  uint16_t v_acc_mm;
  uint16_t s_acc_mms;
  int16_t quat_x;
  int16_t quat_y;
  int16_t quat_z;
  uint8_t fix_type;
  uint8_t flags;  // bit 0 gnssFixOK, bit 1 gps_fresh
  uint8_t hdop_x10;
  uint8_t num_sv;
};

struct TFW_PACKED V2Frame {
  uint8_t sync[2];
  V2Body body;
  uint16_t crc16;
};

static_assert(sizeof(V2Body) == 52, "v2 body is 52 bytes (length byte + 51)");
static_assert(sizeof(V2Frame) == kV2FrameSize, "v2 frame is 56 bytes");
static_assert(offsetof(V2Frame, body) + offsetof(V2Body, itow_ms) == 12, "v2 itow at 12");
static_assert(offsetof(V2Frame, body) + offsetof(V2Body, quat_x) == 44, "v2 quat_x at 44");
static_assert(offsetof(V2Frame, body) + offsetof(V2Body, num_sv) == 53, "v2 num_sv at 53");
static_assert(offsetof(V2Frame, crc16) == 54, "v2 crc at 54");

// Wire structs -> bytes (sync + body + CRC). Return bytes written, 0 if `cap` is too small.
size_t encode_v1(const V1Body& body, uint8_t* out, size_t cap);
size_t encode_v2(const V2Body& body, uint8_t* out, size_t cap);

// A GNSS solution in u-blox NAV-PVT units (what the receiver hands us).
struct NavPvt {
  uint32_t itow_ms = 0;
  int32_t lat_deg7 = 0;
  int32_t lon_deg7 = 0;
  int32_t height_hae_mm = 0;  // NAV-PVT height
  int32_t height_msl_mm = 0;  // NAV-PVT hMSL
  int32_t vel_n_mms = 0;
  int32_t vel_e_mms = 0;
  int32_t vel_d_mms = 0;
  uint32_t h_acc_mm = 0;
  uint32_t v_acc_mm = 0;
  uint32_t s_acc_mms = 0;
  uint8_t fix_type = 0;
  bool gnss_fix_ok = false;
  uint8_t num_sv = 0;
  // HDOP * 100. NAV-PVT carries no HDOP; 0 means "approximate it as the
  // original does, hAcc / 3 m".
  uint16_t hdop_x100 = 0;
};

// Attitude quaternion (Hamilton, w first), any norm; normalised and forced
// to w >= 0 before it is quantised (q and -q are the same rotation).
struct Quat {
  float w = 1.0f, x = 0.0f, y = 0.0f, z = 0.0f;
};

// Quantise a quaternion to the three int16 wire components (x, y, z) * 32767.
void quantize_quat(const Quat& q, int16_t* xyz);

// HDOP * 100 of a solution (from hdop_x100, or hAcc / 3 m when it is 0).
uint16_t hdop_x100_of(const NavPvt& pvt);

V1Body make_v1(uint16_t frame_id, uint32_t timestamp_ms, const NavPvt& pvt, const Quat& q,
               bool gps_fresh);
V2Body make_v2(uint16_t beacon_id, uint16_t frame_id, uint32_t timestamp_ms,
               const NavPvt& pvt, const Quat& q, bool gps_fresh);

}  // namespace beacon
}  // namespace tfw
