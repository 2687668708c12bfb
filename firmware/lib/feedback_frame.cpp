#include "feedback_frame.h"

#include "crc16.h"

namespace tfw {
namespace gimbal {

size_t encode_feedback_v1(uint32_t timestamp_us, float el_rad, float az_rad, float vq_el_v,
                          float vq_az_v, uint8_t* out, size_t cap) {
  if (out == nullptr || cap < kFeedbackV1Size) return 0;
  FeedbackV1 f;
  f.header = kFeedbackV1Header;
  f.timestamp_us = timestamp_us;
  f.el_rad = el_rad;
  f.az_rad = az_rad;
  f.vq_el_v = vq_el_v;
  f.vq_az_v = vq_az_v;
  std::memcpy(out, &f, sizeof f);
  return sizeof f;
}

size_t encode_feedback_v2(const FeedbackV2Body& body, uint8_t* out, size_t cap) {
  FeedbackV2 f;
  f.body = body;
  f.body.length = kFeedbackV2Length;
  f.body.version = kFeedbackV2Version;
  return seal_frame(f, kFeedbackV2Sync0, kFeedbackV2Sync1, out, cap);
}

}  // namespace gimbal
}  // namespace tfw
