// Fixed-capacity text line builder for the firmware's ASCII messages (fault
// dumps, SPIKE / GLITCH lines, start-up prints). No printf, no allocation;
// silently truncates at capacity. Lines end in "\r\n" like Serial.println.
#pragma once

#include <cstddef>
#include <cstdint>

namespace tfw {

class TextLine {
 public:
  static constexpr size_t kCapacity = 96;

  TextLine& str(const char* s);
  TextLine& ch(char c);
  TextLine& i32(int32_t v);
  TextLine& u32(uint32_t v);
  // Fixed-point decimal like printf("%.*f"): `decimals` in 0..6, no exponent,
  // half-to-even on exact ties, "-" on any negative (also "-0.000");
  // non-finite -> "nan" / "inf" / "-inf".
  TextLine& fixed(double v, int decimals);
  TextLine& endl() { return str("\r\n"); }

  const char* data() const { return buf_; }
  size_t size() const { return len_; }
  void clear() {
    len_ = 0;
    buf_[0] = 0;
  }

 private:
  char buf_[kCapacity + 1] = {};
  size_t len_ = 0;
};

}  // namespace tfw
