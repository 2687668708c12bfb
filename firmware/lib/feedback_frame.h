// Gimbal feedback frames, gimbal -> ground (docs/wire/gimbal-link.md).
// Python twin (encoder + streaming parser): common/codec/gimbal_link.py.
//
// v1, 21 bytes, what the original firmware writes (no length, no CRC):
//   0  u8   header 0x46 ('F')
//   1  u32  timestamp_us (micros() since boot)
//   5  f32  elevation shaft angle, rad
//   9  f32  azimuth shaft angle, rad
//   13 f32  elevation Vq, V
//   17 f32  azimuth Vq, V
//
// v2, 59 bytes, ours: sync, length, sequence, velocities, targets, the
// per-axis fault state and counters, CRC-16/CCITT-FALSE:
//   0  u8[2] sync 0xAA 0x47 (not covered by the CRC)
//   2  u8   length: bytes from offset 3 up to the CRC (54 in this layout;
//           receivers accept 54..200 and skip trailing bytes they don't know)
//   3  u8   version = 2
//   4  u16  seq (rolling counter)
//   6  u32  timestamp_us
//   10 f32  el angle, rad        14 f32 az angle, rad
//   18 f32  el velocity, rad/s   22 f32 az velocity, rad/s
//   26 f32  el Vq, V             30 f32 az Vq, V
//   34 f32  el applied target, rad  38 f32 az applied target, rad
//   42 u8   el fault state       43 u8 az fault state   (FaultState)
//   44 u8   el halt reason       45 u8 az halt reason   (HaltReason)
//   46 u8   el runaways          47 u8 az runaways
//   48 u16  el spikes            50 u16 az spikes
//   52 u16  commands accepted (mod 65536)
//   54 u16  command lines rejected (mod 65536)
//   56 u8   flags: bit0 el driven, bit1 az driven, bit2 isolated fault mode
//   57 u16  crc16 over wire bytes 2..56 (length byte included)
#pragma once

#include <cstddef>
#include <cstdint>

#include "wire.h"

namespace tfw {
namespace gimbal {

constexpr uint8_t kFeedbackV1Header = 0x46;
constexpr size_t kFeedbackV1Size = 21;
constexpr uint8_t kFeedbackV2Sync0 = 0xAA;
constexpr uint8_t kFeedbackV2Sync1 = 0x47;
constexpr uint8_t kFeedbackV2Length = 54;
constexpr uint8_t kFeedbackV2Version = 2;
constexpr size_t kFeedbackV2Size = 59;
constexpr uint8_t kFeedbackFlagElDriven = 0x01;
constexpr uint8_t kFeedbackFlagAzDriven = 0x02;
constexpr uint8_t kFeedbackFlagIsolated = 0x04;

struct TFW_PACKED FeedbackV1 {
  uint8_t header;
  uint32_t timestamp_us;
  float el_rad;
  float az_rad;
  float vq_el_v;
  float vq_az_v;
};
static_assert(sizeof(FeedbackV1) == kFeedbackV1Size, "feedback v1 is 21 bytes");
static_assert(offsetof(FeedbackV1, vq_az_v) == 17, "feedback v1 vq_az at 17");

struct TFW_PACKED FeedbackV2Body {  // wire bytes 2..56, covered by the CRC
  uint8_t length;
  uint8_t version;
  uint16_t seq;
  uint32_t timestamp_us;
  float el_rad;
  float az_rad;
  float el_vel_rad_s;
  float az_vel_rad_s;
  float vq_el_v;
  float vq_az_v;
  float el_target_rad;
  float az_target_rad;
  uint8_t el_state;
  uint8_t az_state;
  uint8_t el_halt_reason;
  uint8_t az_halt_reason;
  uint8_t el_runaways;
  uint8_t az_runaways;
  uint16_t el_spikes;
  uint16_t az_spikes;
  uint16_t cmd_ok;
  uint16_t cmd_rejected;
  uint8_t flags;
};

struct TFW_PACKED FeedbackV2 {
  uint8_t sync[2];
  FeedbackV2Body body;
  uint16_t crc16;
};
static_assert(sizeof(FeedbackV2Body) == 1 + kFeedbackV2Length, "v2 body = length byte + length");
static_assert(sizeof(FeedbackV2) == kFeedbackV2Size, "feedback v2 is 59 bytes");
static_assert(offsetof(FeedbackV2, body) + offsetof(FeedbackV2Body, el_state) == 42, "el_state at 42");
static_assert(offsetof(FeedbackV2, body) + offsetof(FeedbackV2Body, flags) == 56, "flags at 56");
static_assert(offsetof(FeedbackV2, crc16) == 57, "crc at 57");

size_t encode_feedback_v1(uint32_t timestamp_us, float el_rad, float az_rad, float vq_el_v,
                          float vq_az_v, uint8_t* out, size_t cap);
// Fills sync, length, version and CRC; the caller's length/version are ignored.
size_t encode_feedback_v2(const FeedbackV2Body& body, uint8_t* out, size_t cap);

}  // namespace gimbal
}  // namespace tfw
