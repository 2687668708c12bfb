// Host harness for a sketch built against the stubs: queues stdin on the
// USB port `Serial`, runs setup() and then loop() for the simulated seconds
// given as argv[1] (default 1), advancing the clock 50 us per loop().
#include <Arduino.h>

#include <cstdio>
#include <cstdlib>
#include <unistd.h>

int main(int argc, char** argv) {
  const double seconds = argc > 1 ? std::atof(argv[1]) : 1.0;
  if (!isatty(0)) {
    uint8_t buf[4096];
    size_t n;
    while ((n = std::fread(buf, 1, sizeof buf, stdin)) > 0) Serial.stub_feed(buf, n);
  }
  tfw_stub_now_us = 1000;
  setup();
  const uint64_t end = tfw_stub_now_us + static_cast<uint64_t>(seconds * 1e6);
  while (tfw_stub_now_us < end) {
    loop();
    tfw_stub_now_us += 50;
  }
  std::fflush(stdout);
  return 0;
}
