// Gimbal command lines, ground -> gimbal (docs/wire/gimbal-link.md):
//
//   E<radians>\n   elevation target shaft angle
//   A<radians>\n   azimuth target shaft angle (unwrapped)
//
// Grammar of <radians>: [+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+) with at most
// kMaxDigits digits in all -- fixed decimal, no exponent, no "nan"/"inf"
// (the ground writes 6 decimals, so at most 9 digits). A line is at most kMaxLineLen bytes before
// its '\n' (one '\r' before the '\n' is tolerated and not counted). |angle|
// must be <= kMaxAbsAngleRad. Everything else is rejected and counted; an
// empty line is ignored. Python twin: common/codec/gimbal_link.py.
#pragma once

#include <cstddef>
#include <cstdint>

namespace tfw {
namespace gimbal {

enum class Axis : uint8_t { Elevation = 0, Azimuth = 1 };

constexpr size_t kMaxLineLen = 32;
constexpr double kMaxAbsAngleRad = 100.0;
constexpr size_t kMaxDigits = 15;

struct Command {
  Axis axis;
  double angle_rad;
};

enum class LineResult : uint8_t {
  Ok = 0,
  Empty = 1,          // nothing before '\n': ignored, not an error
  UnknownCommand = 2, // first byte is not 'E' or 'A' (garbage)
  Overlong = 3,       // more than kMaxLineLen bytes before '\n'
  BadNumber = 4,      // not a number by the grammar above (nan, inf, 1e3, > 15 digits)
  OutOfRange = 5,     // a number, but |angle| > kMaxAbsAngleRad
};

// Parse one line: `s` holds the bytes before '\n' (a trailing '\r' is stripped).
LineResult parse_command_line(const char* s, size_t n, Command* out);

// Parse the grammar above into a double; false if `s` is not such a number.
// Correctly rounded: identical to Python's float() of the same text.
bool parse_fixed_decimal(const char* s, size_t n, double* out);

struct CommandStats {
  uint32_t lines_ok = 0;
  uint32_t rejected_garbage = 0;   // UnknownCommand
  uint32_t rejected_overlong = 0;  // Overlong
  uint32_t rejected_number = 0;    // BadNumber + OutOfRange
  uint32_t empty_lines = 0;
  uint32_t rejected() const { return rejected_garbage + rejected_overlong + rejected_number; }
};

// Non-blocking byte-at-a-time line parser: no allocation, bounded buffer.
class CommandParser {
 public:
  enum class State : uint8_t {
    InLine = 0,      // collecting bytes of the current line
    Discarding = 1,  // line grew past the limit: drop bytes up to the next '\n'
  };

  // Feed one byte. Returns true when it completed a valid command (in *out).
  bool feed(uint8_t byte, Command* out);
  // Convenience: feed a buffer, write up to max_out commands, return how many.
  // Bytes after the max_out-th command are still consumed (commands dropped).
  size_t feed(const uint8_t* data, size_t len, Command* out, size_t max_out);

  const CommandStats& stats() const { return stats_; }
  State state() const { return state_; }
  LineResult last_result() const { return last_; }
  void reset();

 private:
  char line_[kMaxLineLen + 2] = {};  // + room for a '\r' before the '\n'
  size_t len_ = 0;
  State state_ = State::InLine;
  LineResult last_ = LineResult::Empty;
  CommandStats stats_{};
  void count(LineResult r);
};

}  // namespace gimbal
}  // namespace tfw
