// Cross-language vector harness: reads a vector file (written by
// tests/test_firmware_cross.py), runs each vector through firmware/lib and
// prints what the core encodes, in hex. Built for the host
// (build/vector_harness) and for the Cortex-M7 (build/cross/vector_harness.elf,
// run under QEMU with semihosting: the file is read through the host), so
// the Python test compares three things byte for byte: the Python codecs,
// the host build and the M7 build.
//
//   vector_harness FILE
//
// Input: one vector per line, a tag and space-separated fields; integers in
// decimal, floats as the hex of their IEEE bits (f32: 8 digits, f64: 16), so
// no decimal conversion stands between the two sides. Output: one line per
// vector (runs: several lines, then an end line), the tag first. Lines that
// start with '#' are comments (the M7 build adds "# stack ..." figures).
//
//   b1 frame_id ts lat lon alt vn ve vd qx qy qz gps_fix gps_fresh      -> b1 HEX
//   b2 beacon_id frame_id ts itow lat lon hae msl vn ve vd hacc vacc sacc
//      qx qy qz fix flags hdop_x10 num_sv                                -> b2 HEX
//   bm version beacon_id frame_id ts PVT(15) qw qx qy qz(f32) fresh      -> bm HEX
//      PVT = itow lat lon hae msl vn ve vd hacc vacc sacc fix fix_ok num_sv hdop_x100
//   f1 ts el az vq_el vq_az(f32)                                         -> f1 HEX
//   f2 seq ts el az el_vel az_vel vq_el vq_az el_tgt az_tgt(f32)
//      el_state az_state el_reason az_reason el_run az_run el_spk az_spk
//      cmd_ok cmd_rej flags                                              -> f2 HEX
//   cl HEX_OF_LINE (or -)                -> cl result axis angle(f64)
//   fr mode  ... ft t_us vel_e ang_e vq_e vel_a ang_a vq_a(f32) ... fe
//        -> fs tick el az (on every state change), fl tick text, fe ticks
//   gr version mode ... gx HEX (ground bytes) | gt t_us el_ang el_vel az_ang az_vel(f32) ... ge
//        -> gs HEX (everything the core wrote), ge ticks
//   br version beacon_id interval_ms ... bg PVT(15) | bp pressure_pa(f64)
//        | bi now_ms qw qx qy qz ax ay az dt(f32) ... be
//        -> bs HEX (all frames), bx x[9](f64), be frames
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <new>

#include "beacon_core.h"
#include "fault_machine.h"
#include "feedback_frame.h"
#include "gimbal_command.h"
#include "gimbal_core.h"
#include "telemetry_frame.h"

#ifdef __arm__
#include "semihost.h"
#define STACK_PAINT() tfw_stack_paint(16384)
#define STACK_USED() tfw_stack_used()
#else
#define STACK_PAINT() ((void)0)
#define STACK_USED() static_cast<size_t>(0)
#endif

using namespace tfw;

namespace {

// ---- tokenizer over one input line
struct Fields {
  char* save = nullptr;
  bool ok = true;
  explicit Fields(char* line) { save = line; }
  const char* next() {
    while (*save == ' ' || *save == '\t') ++save;
    if (*save == 0 || *save == '\n' || *save == '\r') {
      ok = false;
      return "0";
    }
    const char* start = save;
    while (*save && *save != ' ' && *save != '\t' && *save != '\n' && *save != '\r') ++save;
    if (*save) *save++ = 0;
    return start;
  }
  int64_t i() { return std::strtoll(next(), nullptr, 10); }
  float f32() {
    const uint32_t bits = static_cast<uint32_t>(std::strtoul(next(), nullptr, 16));
    float v;
    std::memcpy(&v, &bits, 4);
    return v;
  }
  double f64() {
    const uint64_t bits = std::strtoull(next(), nullptr, 16);
    double v;
    std::memcpy(&v, &bits, 8);
    return v;
  }
};

// ---- output
void put_hex(const char* tag, const uint8_t* data, size_t n) {
  static const char kHex[] = "0123456789abcdef";
  std::fputs(tag, stdout);
  std::fputc(' ', stdout);
  char chunk[513];
  size_t k = 0;
  for (size_t i = 0; i < n; ++i) {
    chunk[k++] = kHex[data[i] >> 4];
    chunk[k++] = kHex[data[i] & 15];
    if (k == 512) {
      chunk[k] = 0;
      std::fputs(chunk, stdout);
      k = 0;
    }
  }
  chunk[k] = 0;
  std::fputs(chunk, stdout);
  std::fputc('\n', stdout);
}

void put_f64(double v) {  // " " + 16 hex digits (no PRIx64: newlib hides it in C++)
  uint64_t bits;
  std::memcpy(&bits, &v, 8);
  char s[18];
  s[0] = ' ';
  for (int i = 16; i >= 1; --i, bits >>= 4) s[i] = "0123456789abcdef"[bits & 15u];
  s[17] = 0;
  std::fputs(s, stdout);
}

int hex_nibble(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

size_t from_hex(const char* s, uint8_t* out, size_t cap) {
  size_t n = 0;
  if (std::strcmp(s, "-") == 0) return 0;
  while (s[0] && s[1] && n < cap) {
    const int hi = hex_nibble(s[0]), lo = hex_nibble(s[1]);
    if (hi < 0 || lo < 0) break;
    out[n++] = static_cast<uint8_t>((hi << 4) | lo);
    s += 2;
  }
  return n;
}

beacon::NavPvt read_pvt(Fields& f) {
  beacon::NavPvt p;
  p.itow_ms = static_cast<uint32_t>(f.i());
  p.lat_deg7 = static_cast<int32_t>(f.i());
  p.lon_deg7 = static_cast<int32_t>(f.i());
  p.height_hae_mm = static_cast<int32_t>(f.i());
  p.height_msl_mm = static_cast<int32_t>(f.i());
  p.vel_n_mms = static_cast<int32_t>(f.i());
  p.vel_e_mms = static_cast<int32_t>(f.i());
  p.vel_d_mms = static_cast<int32_t>(f.i());
  p.h_acc_mm = static_cast<uint32_t>(f.i());
  p.v_acc_mm = static_cast<uint32_t>(f.i());
  p.s_acc_mms = static_cast<uint32_t>(f.i());
  p.fix_type = static_cast<uint8_t>(f.i());
  p.gnss_fix_ok = f.i() != 0;
  p.num_sv = static_cast<uint8_t>(f.i());
  p.hdop_x100 = static_cast<uint16_t>(f.i());
  return p;
}

// ---- byte sinks for the runs
uint8_t g_stream[1 << 17];
size_t g_stream_len = 0;

struct StreamSink final : gimbal::ByteSink {
  void write(const uint8_t* data, size_t len) override {
    for (size_t i = 0; i < len && g_stream_len < sizeof g_stream; ++i) g_stream[g_stream_len++] = data[i];
  }
};

struct LinePrinter final : gimbal::LineSink {
  uint32_t tick = 0;
  void line(const char* text, size_t len) override {
    std::printf("fl %u %.*s\n", static_cast<unsigned>(tick), static_cast<int>(len), text);
  }
};

// The runs keep their state here (static: no heap, and the M7's stack stays small).
gimbal::FaultMachine* g_fault = nullptr;
alignas(gimbal::FaultMachine) unsigned char g_fault_mem[sizeof(gimbal::FaultMachine)];
LinePrinter g_fault_lines;
uint32_t g_fault_ticks = 0;
uint8_t g_fault_state[2] = {0xFF, 0xFF};

StreamSink g_sink;
gimbal::GimbalCore* g_gimbal = nullptr;
alignas(gimbal::GimbalCore) unsigned char g_gimbal_mem[sizeof(gimbal::GimbalCore)];
uint32_t g_gimbal_ticks = 0;

beacon::BeaconCore* g_beacon = nullptr;
alignas(beacon::BeaconCore) unsigned char g_beacon_mem[sizeof(beacon::BeaconCore)];

size_t g_stack_gimbal_tick = 0, g_stack_gimbal_rx = 0, g_stack_fault_step = 0;
size_t g_stack_beacon_imu = 0, g_stack_beacon_gps = 0, g_stack_beacon_baro = 0;

void keep_max(size_t* worst, size_t v) {
  if (v > *worst) *worst = v;
}

bool handle(char* line) {
  Fields f(line);
  const char* tag = f.next();
  if (!f.ok || tag[0] == '#') return true;
  uint8_t out[128];
  if (std::strcmp(tag, "b1") == 0) {
    beacon::V1Body b{};
    b.frame_id = static_cast<uint16_t>(f.i());
    b.timestamp_ms = static_cast<uint32_t>(f.i());
    b.lat_deg7 = static_cast<int32_t>(f.i());
    b.lon_deg7 = static_cast<int32_t>(f.i());
    b.alt_cm = static_cast<int16_t>(f.i());
    b.vel_n_cms = static_cast<int16_t>(f.i());
    b.vel_e_cms = static_cast<int16_t>(f.i());
    b.vel_d_cms = static_cast<int16_t>(f.i());
    b.quat_x = static_cast<int16_t>(f.i());
    b.quat_y = static_cast<int16_t>(f.i());
    b.quat_z = static_cast<int16_t>(f.i());
    b.gps_fix = static_cast<uint8_t>(f.i());
    b.gps_fresh = static_cast<uint8_t>(f.i());
    put_hex("b1", out, beacon::encode_v1(b, out, sizeof out));
  } else if (std::strcmp(tag, "b2") == 0) {
    beacon::V2Body b{};
    b.beacon_id = static_cast<uint16_t>(f.i());
    b.frame_id = static_cast<uint16_t>(f.i());
    b.timestamp_ms = static_cast<uint32_t>(f.i());
    b.itow_ms = static_cast<uint32_t>(f.i());
    b.lat_deg7 = static_cast<int32_t>(f.i());
    b.lon_deg7 = static_cast<int32_t>(f.i());
    b.height_hae_mm = static_cast<int32_t>(f.i());
    b.height_msl_mm = static_cast<int32_t>(f.i());
    b.vel_n_cms = static_cast<int16_t>(f.i());
    b.vel_e_cms = static_cast<int16_t>(f.i());
    b.vel_d_cms = static_cast<int16_t>(f.i());
    b.h_acc_mm = static_cast<uint16_t>(f.i());
    b.v_acc_mm = static_cast<uint16_t>(f.i());
    b.s_acc_mms = static_cast<uint16_t>(f.i());
    b.quat_x = static_cast<int16_t>(f.i());
    b.quat_y = static_cast<int16_t>(f.i());
    b.quat_z = static_cast<int16_t>(f.i());
    b.fix_type = static_cast<uint8_t>(f.i());
    b.flags = static_cast<uint8_t>(f.i());
    b.hdop_x10 = static_cast<uint8_t>(f.i());
    b.num_sv = static_cast<uint8_t>(f.i());
    put_hex("b2", out, beacon::encode_v2(b, out, sizeof out));
  } else if (std::strcmp(tag, "bm") == 0) {
    const int version = static_cast<int>(f.i());
    const uint16_t beacon_id = static_cast<uint16_t>(f.i());
    const uint16_t frame_id = static_cast<uint16_t>(f.i());
    const uint32_t ts = static_cast<uint32_t>(f.i());
    const beacon::NavPvt p = read_pvt(f);
    beacon::Quat q;
    q.w = f.f32();
    q.x = f.f32();
    q.y = f.f32();
    q.z = f.f32();
    const bool fresh = f.i() != 0;
    const size_t n = version == 1
                         ? beacon::encode_v1(beacon::make_v1(frame_id, ts, p, q, fresh), out, sizeof out)
                         : beacon::encode_v2(beacon::make_v2(beacon_id, frame_id, ts, p, q, fresh), out,
                                             sizeof out);
    put_hex("bm", out, n);
  } else if (std::strcmp(tag, "f1") == 0) {
    const uint32_t ts = static_cast<uint32_t>(f.i());
    const float el = f.f32(), az = f.f32(), vqe = f.f32(), vqa = f.f32();
    put_hex("f1", out, gimbal::encode_feedback_v1(ts, el, az, vqe, vqa, out, sizeof out));
  } else if (std::strcmp(tag, "f2") == 0) {
    gimbal::FeedbackV2Body b{};
    b.seq = static_cast<uint16_t>(f.i());
    b.timestamp_us = static_cast<uint32_t>(f.i());
    b.el_rad = f.f32();
    b.az_rad = f.f32();
    b.el_vel_rad_s = f.f32();
    b.az_vel_rad_s = f.f32();
    b.vq_el_v = f.f32();
    b.vq_az_v = f.f32();
    b.el_target_rad = f.f32();
    b.az_target_rad = f.f32();
    b.el_state = static_cast<uint8_t>(f.i());
    b.az_state = static_cast<uint8_t>(f.i());
    b.el_halt_reason = static_cast<uint8_t>(f.i());
    b.az_halt_reason = static_cast<uint8_t>(f.i());
    b.el_runaways = static_cast<uint8_t>(f.i());
    b.az_runaways = static_cast<uint8_t>(f.i());
    b.el_spikes = static_cast<uint16_t>(f.i());
    b.az_spikes = static_cast<uint16_t>(f.i());
    b.cmd_ok = static_cast<uint16_t>(f.i());
    b.cmd_rejected = static_cast<uint16_t>(f.i());
    b.flags = static_cast<uint8_t>(f.i());
    put_hex("f2", out, gimbal::encode_feedback_v2(b, out, sizeof out));
  } else if (std::strcmp(tag, "cl") == 0) {
    uint8_t bytes[64];
    const size_t n = from_hex(f.next(), bytes, sizeof bytes);
    gimbal::Command c{gimbal::Axis::Elevation, 0.0};
    const gimbal::LineResult r = gimbal::parse_command_line(reinterpret_cast<const char*>(bytes), n, &c);
    std::printf("cl %d %d", static_cast<int>(r), r == gimbal::LineResult::Ok ? static_cast<int>(c.axis) : 0);
    put_f64(r == gimbal::LineResult::Ok ? c.angle_rad : 0.0);
    std::printf("\n");
  } else if (std::strcmp(tag, "fr") == 0) {
    const gimbal::FaultMode mode = f.i() == 0 ? gimbal::FaultMode::BoardHalt : gimbal::FaultMode::Isolated;
    g_fault = new (g_fault_mem) gimbal::FaultMachine(mode);
    g_fault_ticks = 0;
    g_fault_state[0] = g_fault_state[1] = 0xFF;
  } else if (std::strcmp(tag, "ft") == 0 && g_fault != nullptr) {
    const uint32_t t = static_cast<uint32_t>(f.i());
    float vel[2], ang[2], vq[2];
    vel[0] = f.f32();
    ang[0] = f.f32();
    vq[0] = f.f32();
    vel[1] = f.f32();
    ang[1] = f.f32();
    vq[1] = f.f32();
    gimbal::FaultEvent ev[2];
    g_fault_lines.tick = g_fault_ticks;
    STACK_PAINT();
    g_fault->step(t, vel, ang, vq, ev, &g_fault_lines);
    keep_max(&g_stack_fault_step, STACK_USED());
    const uint8_t se = static_cast<uint8_t>(g_fault->axis(0).state());
    const uint8_t sa = static_cast<uint8_t>(g_fault->axis(1).state());
    if (se != g_fault_state[0] || sa != g_fault_state[1]) {
      std::printf("fs %u %u %u\n", static_cast<unsigned>(g_fault_ticks), se, sa);
      g_fault_state[0] = se;
      g_fault_state[1] = sa;
    }
    ++g_fault_ticks;
  } else if (std::strcmp(tag, "fe") == 0) {
    std::printf("fe %u\n", static_cast<unsigned>(g_fault_ticks));
    g_fault = nullptr;
  } else if (std::strcmp(tag, "gr") == 0) {
    gimbal::GimbalConfig cfg;
    cfg.feedback_version = static_cast<uint8_t>(f.i());
    cfg.fault_mode = f.i() == 0 ? gimbal::FaultMode::BoardHalt : gimbal::FaultMode::Isolated;
    g_stream_len = 0;
    g_gimbal = new (g_gimbal_mem) gimbal::GimbalCore(cfg, g_sink);
    g_gimbal_ticks = 0;
  } else if (std::strcmp(tag, "gx") == 0 && g_gimbal != nullptr) {
    uint8_t bytes[256];
    const size_t n = from_hex(f.next(), bytes, sizeof bytes);
    STACK_PAINT();
    g_gimbal->on_rx(bytes, n);
    keep_max(&g_stack_gimbal_rx, STACK_USED());
  } else if (std::strcmp(tag, "gt") == 0 && g_gimbal != nullptr) {
    const uint32_t t = static_cast<uint32_t>(f.i());
    gimbal::AxisMeasurement m[2];
    m[0].angle_rad = f.f32();
    m[0].vel_rad_s = f.f32();
    m[1].angle_rad = f.f32();
    m[1].vel_rad_s = f.f32();
    STACK_PAINT();
    g_gimbal->tick(t, m);
    keep_max(&g_stack_gimbal_tick, STACK_USED());
    ++g_gimbal_ticks;
  } else if (std::strcmp(tag, "ge") == 0) {
    put_hex("gs", g_stream, g_stream_len);
    std::printf("ge %u\n", static_cast<unsigned>(g_gimbal_ticks));
    g_gimbal = nullptr;
  } else if (std::strcmp(tag, "br") == 0) {
    beacon::BeaconConfig cfg;
    cfg.frame_version = static_cast<uint8_t>(f.i());
    cfg.beacon_id = static_cast<uint16_t>(f.i());
    cfg.frame_interval_ms = static_cast<uint16_t>(f.i());
    g_stream_len = 0;
    g_beacon = new (g_beacon_mem) beacon::BeaconCore(cfg);
  } else if (std::strcmp(tag, "bg") == 0 && g_beacon != nullptr) {
    const beacon::NavPvt p = read_pvt(f);
    STACK_PAINT();
    g_beacon->on_gps(p);
    keep_max(&g_stack_beacon_gps, STACK_USED());
  } else if (std::strcmp(tag, "bp") == 0 && g_beacon != nullptr) {
    const double pa = f.f64();
    STACK_PAINT();
    g_beacon->on_baro(pa);
    keep_max(&g_stack_beacon_baro, STACK_USED());
  } else if (std::strcmp(tag, "bi") == 0 && g_beacon != nullptr) {
    const uint32_t now_ms = static_cast<uint32_t>(f.i());
    beacon::Quat q;
    q.w = f.f32();
    q.x = f.f32();
    q.y = f.f32();
    q.z = f.f32();
    float acc[3];
    acc[0] = f.f32();
    acc[1] = f.f32();
    acc[2] = f.f32();
    const float dt = f.f32();
    STACK_PAINT();
    const size_t n = g_beacon->on_imu(now_ms, q, acc, dt, out, sizeof out);
    keep_max(&g_stack_beacon_imu, STACK_USED());
    g_sink.write(out, n);
  } else if (std::strcmp(tag, "be") == 0 && g_beacon != nullptr) {
    put_hex("bs", g_stream, g_stream_len);
    std::printf("bx");
    for (int i = 0; i < ekf::Ekf9::kN; ++i) put_f64(g_beacon->ekf().x()[i]);
    std::printf("\nbe %u\n", static_cast<unsigned>(g_beacon->frames_sent()));
    g_beacon = nullptr;
  } else {
    std::printf("error unknown or out-of-order vector tag '%s'\n", tag);
    return false;
  }
  if (!f.ok) {
    std::printf("error vector '%s' has too few fields\n", tag);
    return false;
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: vector_harness FILE\n");
    return 2;
  }
  std::FILE* in = std::fopen(argv[1], "r");
  if (in == nullptr) {
    std::printf("error cannot open %s\n", argv[1]);
    return 2;
  }
  static char line[8192];
  int bad = 0;
  while (std::fgets(line, sizeof line, in) != nullptr) {
    if (!handle(line)) ++bad;
  }
  std::fclose(in);
#ifdef __arm__
  std::printf("# stack GimbalCore::tick %u\n", static_cast<unsigned>(g_stack_gimbal_tick));
  std::printf("# stack GimbalCore::on_rx %u\n", static_cast<unsigned>(g_stack_gimbal_rx));
  std::printf("# stack FaultMachine::step %u\n", static_cast<unsigned>(g_stack_fault_step));
  std::printf("# stack BeaconCore::on_imu %u\n", static_cast<unsigned>(g_stack_beacon_imu));
  std::printf("# stack BeaconCore::on_gps %u\n", static_cast<unsigned>(g_stack_beacon_gps));
  std::printf("# stack BeaconCore::on_baro %u\n", static_cast<unsigned>(g_stack_beacon_baro));
#endif
  std::printf("end %d\n", bad);
  return bad == 0 ? 0 : 1;
}
