#include "text_out.h"

#include <cmath>

namespace tfw {

TextLine& TextLine::ch(char c) {
  if (len_ < kCapacity) {
    buf_[len_++] = c;
    buf_[len_] = 0;
  }
  return *this;
}

TextLine& TextLine::str(const char* s) {
  while (s != nullptr && *s) ch(*s++);
  return *this;
}

TextLine& TextLine::u32(uint32_t v) {
  char tmp[10];
  int n = 0;
  do {
    tmp[n++] = static_cast<char>('0' + v % 10u);
    v /= 10u;
  } while (v != 0 && n < 10);
  while (n > 0) ch(tmp[--n]);
  return *this;
}

TextLine& TextLine::i32(int32_t v) {
  if (v < 0) {
    ch('-');
    return u32(static_cast<uint32_t>(-(static_cast<int64_t>(v))));
  }
  return u32(static_cast<uint32_t>(v));
}

TextLine& TextLine::fixed(double v, int decimals) {
  if (std::isnan(v)) return str("nan");
  if (std::isinf(v)) return str(v > 0 ? "inf" : "-inf");
  if (decimals < 0) decimals = 0;
  if (decimals > 6) decimals = 6;
  uint64_t scale = 1;
  for (int i = 0; i < decimals; ++i) scale *= 10u;
  double a = std::fabs(v);
  if (a > 1e12) a = 1e12;  // keep within uint64 after scaling
  // Round half to even, like printf / Python's format. The product is exact
  // for float inputs (24 + 14 mantissa bits), so this is correct rounding.
  const double scaled = a * static_cast<double>(scale);
  const double fl = std::floor(scaled);
  const double rem = scaled - fl;
  uint64_t q = static_cast<uint64_t>(fl);
  if (rem > 0.5 || (rem == 0.5 && (q & 1u) != 0)) ++q;
  const uint64_t ip = q / scale, fp = q % scale;
  if (std::signbit(v)) ch('-');  // "-0.000" like printf
  char tmp[20];
  int n = 0;
  uint64_t t = ip;
  do {
    tmp[n++] = static_cast<char>('0' + t % 10u);
    t /= 10u;
  } while (t != 0 && n < 20);
  while (n > 0) ch(tmp[--n]);
  if (decimals > 0) {
    ch('.');
    uint64_t div = scale / 10u;
    for (int i = 0; i < decimals; ++i, div /= 10u) ch(static_cast<char>('0' + (fp / div) % 10u));
  }
  return *this;
}

}  // namespace tfw
