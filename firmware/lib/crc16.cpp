#include "crc16.h"

namespace tfw {

namespace {

// 256-entry table built at compile time (MSB-first, poly 0x1021).
struct Crc16Table {
  uint16_t v[256];
  constexpr Crc16Table() : v() {
    for (unsigned i = 0; i < 256; ++i) {
      uint16_t c = static_cast<uint16_t>(i << 8);
      for (int b = 0; b < 8; ++b) {
        c = static_cast<uint16_t>((c & 0x8000u) ? ((c << 1) ^ 0x1021u) : (c << 1));
      }
      v[i] = c;
    }
  }
};

constexpr Crc16Table kTable{};
static_assert(kTable.v[1] == 0x1021, "CRC table generation");

}  // namespace

uint16_t crc16_ccitt_false(const uint8_t* data, size_t len, uint16_t crc) {
  for (size_t i = 0; i < len; ++i) {
    crc = static_cast<uint16_t>((crc << 8) ^ kTable.v[((crc >> 8) ^ data[i]) & 0xFFu]);
  }
  return crc;
}

bool crc16_self_test() {
  static const uint8_t kCheck[9] = {'1', '2', '3', '4', '5', '6', '7', '8', '9'};
  return crc16_ccitt_false(kCheck, sizeof kCheck) == kCrc16Check;
}

}  // namespace tfw
