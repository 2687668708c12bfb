// Host stub of the parts of the Arduino / Teensyduino core API that the
// sketches use. Just enough to compile and link them on the host and run
// them against a simulated clock (stub_impl.cpp, host_main.cpp); it does not
// model timing, interrupts or the USB stack.
#pragma once

#include <math.h>
#include <stddef.h>
#include <stdint.h>

uint32_t micros();
uint32_t millis();
void delay(uint32_t ms);
void delayMicroseconds(uint32_t us);

constexpr uint8_t INPUT = 0, OUTPUT = 1, INPUT_PULLUP = 2;
constexpr uint8_t LOW = 0, HIGH = 1;
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t value);

class Stream {
 public:
  virtual ~Stream() = default;
  virtual int available() = 0;
  virtual int read() = 0;
  virtual size_t write(const uint8_t* data, size_t len) = 0;
  size_t write(uint8_t b) { return write(&b, 1); }
  virtual int availableForWrite() { return 4096; }
  size_t print(const char* s);
  size_t println(const char* s);
  size_t println() { return print("\r\n"); }
};

// One serial port (USB `Serial` or a UART). Input comes from a buffer the
// host harness fills; output goes to stdout for the port named by the
// environment variable TFW_STUB_STDOUT (default "Serial"), else to stderr.
class HardwareSerial : public Stream {
 public:
  explicit HardwareSerial(const char* name) : name_(name) {}
  void begin(uint32_t baud) { baud_ = baud; }
  void end() {}
  int available() override;
  int read() override;
  size_t write(const uint8_t* data, size_t len) override;
  using Stream::write;
  explicit operator bool() const { return true; }
  const char* name() const { return name_; }
  uint32_t baud() const { return baud_; }
  // Host harness: queue bytes for read().
  void stub_feed(const uint8_t* data, size_t len);

 private:
  const char* name_;
  uint32_t baud_ = 0;
};

extern HardwareSerial Serial;   // USB
extern HardwareSerial Serial1;
extern HardwareSerial Serial2;
extern HardwareSerial Serial3;

// The sketch's entry points.
void setup();
void loop();

// Simulated time, advanced by the harness and by delay().
extern uint64_t tfw_stub_now_us;
