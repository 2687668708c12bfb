// CRC-16/CCITT-FALSE: polynomial 0x1021, initial value 0xFFFF, no reflection,
// no final xor. Check value: ASCII "123456789" -> 0x29B1. Python's
// binascii.crc_hqx(data, 0xFFFF) computes the same.
#pragma once

#include <cstddef>
#include <cstdint>

namespace tfw {

constexpr uint16_t kCrc16Init = 0xFFFF;
constexpr uint16_t kCrc16Check = 0x29B1;  // of "123456789"

// CRC over `len` bytes, continuing from `crc` (pass the previous result to
// checksum a message in pieces).
uint16_t crc16_ccitt_false(const uint8_t* data, size_t len, uint16_t crc = kCrc16Init);

// True when the implementation reproduces the check value. The sketches call
// it once at start-up and refuse to transmit if it fails.
bool crc16_self_test();

}  // namespace tfw
