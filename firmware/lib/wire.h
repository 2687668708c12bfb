// Wire-struct helpers shared by every frame in firmware/lib.
//
// Frames are declared as packed structs that mirror the byte tables in
// docs/wire/*.md field for field; each one carries a static_assert on its
// size (and the important offsets), so a layout slip fails the build, not
// the link. They are serialised by memcpy, which is only correct on a
// little-endian machine: the Teensy (Cortex-M7) and every host we test on
// are, and the assert below stops any other from compiling.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>

#include "crc16.h"

#if !defined(__BYTE_ORDER__) || (__BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__)
#error "firmware/lib serialises wire structs by memcpy: little-endian targets only"
#endif

#define TFW_PACKED __attribute__((packed))

namespace tfw {

inline int32_t clamp_i32(int64_t v, int32_t lo, int32_t hi) {
  return v < lo ? lo : (v > hi ? hi : static_cast<int32_t>(v));
}

inline int16_t clamp_i16(int64_t v) { return static_cast<int16_t>(clamp_i32(v, -32768, 32767)); }

inline uint16_t clamp_u16(int64_t v) { return static_cast<uint16_t>(clamp_i32(v, 0, 65535)); }

inline uint8_t clamp_u8(int64_t v) { return static_cast<uint8_t>(clamp_i32(v, 0, 255)); }

// Integer division rounding half away from zero (den > 0): 15/10 -> 2, -15/10 -> -2.
inline int64_t div_round(int64_t num, int64_t den) {
  return num >= 0 ? (num + den / 2) / den : -((-num + den / 2) / den);
}

// Nearest integer, half away from zero; saturates instead of overflowing and maps NaN to 0.
inline int64_t round_sat(double x) {
  if (!(x == x)) return 0;
  if (x >= 9.0e18) return INT64_C(9000000000000000000);
  if (x <= -9.0e18) return -INT64_C(9000000000000000000);
  return static_cast<int64_t>(x >= 0.0 ? x + 0.5 : x - 0.5);
}


// The shape every framed wire struct shares ({sync[2], body, crc16}): set the
// sync bytes, CRC the body, copy the frame out. Returns the bytes written,
// 0 if `out` is too small.
template <typename Frame>
size_t seal_frame(Frame& f, uint8_t sync0, uint8_t sync1, uint8_t* out, size_t cap) {
  if (out == nullptr || cap < sizeof f) return 0;
  f.sync[0] = sync0;
  f.sync[1] = sync1;
  f.crc16 = crc16_ccitt_false(reinterpret_cast<const uint8_t*>(&f.body), sizeof f.body);
  std::memcpy(out, &f, sizeof f);
  return sizeof f;
}

}  // namespace tfw
