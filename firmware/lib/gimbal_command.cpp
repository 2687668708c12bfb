#include "gimbal_command.h"

#include <cmath>

namespace tfw {
namespace gimbal {

namespace {

constexpr double kPow10[16] = {1e0, 1e1, 1e2,  1e3,  1e4,  1e5,  1e6,  1e7,
                               1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15};

inline bool is_digit(char c) { return c >= '0' && c <= '9'; }

}  // namespace

bool parse_fixed_decimal(const char* s, size_t n, double* out) {
  size_t i = 0;
  bool neg = false;
  if (i < n && (s[i] == '+' || s[i] == '-')) {
    neg = s[i] == '-';
    ++i;
  }
  uint64_t mant = 0;
  int digits = 0, frac_digits = 0;
  for (; i < n && is_digit(s[i]); ++i, ++digits) mant = mant * 10u + static_cast<uint64_t>(s[i] - '0');
  if (i < n && s[i] == '.') {
    ++i;
    for (; i < n && is_digit(s[i]); ++i, ++digits, ++frac_digits)
      mant = mant * 10u + static_cast<uint64_t>(s[i] - '0');
  }
  if (i != n || digits == 0 || digits > static_cast<int>(kMaxDigits)) return false;
  // mant < 10^15 < 2^53 and 10^k (k <= 15) are exact doubles, so one
  // correctly rounded division gives the correctly rounded value: exactly
  // what Python's float() returns for the same text.
  const double v = static_cast<double>(mant) / kPow10[frac_digits];
  *out = neg ? -v : v;
  return true;
}

LineResult parse_command_line(const char* s, size_t n, Command* out) {
  if (n > 0 && s[n - 1] == '\r') --n;
  if (n == 0) return LineResult::Empty;
  if (n > kMaxLineLen) return LineResult::Overlong;
  Axis axis;
  if (s[0] == 'E') {
    axis = Axis::Elevation;
  } else if (s[0] == 'A') {
    axis = Axis::Azimuth;
  } else {
    return LineResult::UnknownCommand;
  }
  double v = 0.0;
  if (!parse_fixed_decimal(s + 1, n - 1, &v) || !std::isfinite(v)) return LineResult::BadNumber;
  if (std::fabs(v) > kMaxAbsAngleRad) return LineResult::OutOfRange;
  out->axis = axis;
  out->angle_rad = v;
  return LineResult::Ok;
}

void CommandParser::reset() {
  len_ = 0;
  state_ = State::InLine;
  last_ = LineResult::Empty;
  stats_ = CommandStats{};
}

void CommandParser::count(LineResult r) {
  last_ = r;
  switch (r) {
    case LineResult::Ok: ++stats_.lines_ok; break;
    case LineResult::Empty: ++stats_.empty_lines; break;
    case LineResult::UnknownCommand: ++stats_.rejected_garbage; break;
    case LineResult::Overlong: ++stats_.rejected_overlong; break;
    case LineResult::BadNumber:
    case LineResult::OutOfRange: ++stats_.rejected_number; break;
  }
}

bool CommandParser::feed(uint8_t byte, Command* out) {
  if (byte == '\n') {
    bool ok = false;
    if (state_ == State::Discarding) {
      count(LineResult::Overlong);
    } else {
      Command c{Axis::Elevation, 0.0};
      const LineResult r = parse_command_line(line_, len_, &c);
      count(r);
      if (r == LineResult::Ok) {
        *out = c;
        ok = true;
      }
    }
    len_ = 0;
    state_ = State::InLine;
    return ok;
  }
  if (state_ == State::Discarding) return false;
  if (len_ >= kMaxLineLen + 1) {  // kMaxLineLen bytes + a possible '\r' already held
    state_ = State::Discarding;
    len_ = 0;
    return false;
  }
  line_[len_++] = static_cast<char>(byte);
  return false;
}

size_t CommandParser::feed(const uint8_t* data, size_t len, Command* out, size_t max_out) {
  size_t n = 0;
  for (size_t i = 0; i < len; ++i) {
    Command c{Axis::Elevation, 0.0};
    if (feed(data[i], &c) && n < max_out) out[n++] = c;
  }
  return n;
}

}  // namespace gimbal
}  // namespace tfw
