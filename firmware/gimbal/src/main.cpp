// Gimbal controller, Teensy 4.1 + SimpleFOC 2.4: two GBM5208 gimbal motors
// on 3-PWM drivers, AS5048A encoders on separate SPI buses, USB serial link
// to the ground station (docs/wire/gimbal-link.md).
//
// A thin sketch: SimpleFOC does commutation (loopFOC, torque/voltage mode);
// the angle/velocity loops, notch filters, slew limiting, fault state machine,
// command parsing and feedback frames live in firmware/lib/gimbal_core.* and
// are tested on the host. Wiring, build, flash and calibration: ../README.md.
#include <Arduino.h>
#include <SPI.h>
#include <SimpleFOC.h>

#include "crc16.h"
#include "gimbal_core.h"

// Build options (platformio.ini build_flags):
#ifndef GIMBAL_FEEDBACK_VERSION
#define GIMBAL_FEEDBACK_VERSION 2  // 1 = the original's 21-byte frame, for old ground stations
#endif
#ifndef GIMBAL_FAULT_ISOLATED
#define GIMBAL_FAULT_ISOLATED 1  // 0 = a whole-board halt (our text; the original's fault logic differs: docs/wire/gimbal-link.md)
#endif

namespace {

// ---- wiring (see README.md) -------------------------------------------
constexpr int kElPwmA = 2, kElPwmB = 3, kElPwmC = 4, kElEnable = 5;
constexpr int kAzPwmA = 6, kAzPwmB = 7, kAzPwmC = 8, kAzEnable = 9;
constexpr int kElEncoderCs = 10;  // SPI  (MOSI 11, MISO 12, SCK 13)
constexpr int kAzEncoderCs = 0;   // SPI1 (MOSI1 26, MISO1 1, SCK1 27)
constexpr int kPolePairs = 7;     // GBM5208: 12N14P
constexpr float kSupplyV = 12.0f;
constexpr uint32_t kPwmHz = 25000;
constexpr uint32_t kTickUs = 500;  // 2 kHz control loop

BLDCMotor motor_el(kPolePairs);
BLDCMotor motor_az(kPolePairs);
BLDCDriver3PWM driver_el(kElPwmA, kElPwmB, kElPwmC, kElEnable);
BLDCDriver3PWM driver_az(kAzPwmA, kAzPwmB, kAzPwmC, kAzEnable);
MagneticSensorSPI encoder_el(AS5048_SPI, kElEncoderCs);
MagneticSensorSPI encoder_az(AS5048_SPI, kAzEncoderCs);

// USB serial as the core's byte sink. A frame or line that does not fit the
// USB buffer right now is dropped (counted) rather than stalling the loop.
class UsbSink final : public tfw::gimbal::ByteSink {
 public:
  void write(const uint8_t* data, size_t len) override {
    if (Serial.availableForWrite() < static_cast<int>(len)) {
      ++dropped;
      return;
    }
    Serial.write(data, len);
  }
  uint32_t dropped = 0;
};

UsbSink usb_sink;

tfw::gimbal::GimbalConfig make_config() {
  tfw::gimbal::GimbalConfig cfg;
  cfg.feedback_version = GIMBAL_FEEDBACK_VERSION;
  cfg.fault_mode = GIMBAL_FAULT_ISOLATED ? tfw::gimbal::FaultMode::Isolated
                                         : tfw::gimbal::FaultMode::BoardHalt;
  cfg.nominal_tick_us = kTickUs;
  return cfg;
}

tfw::gimbal::GimbalCore core(make_config(), usb_sink);

bool driven[2] = {false, false};
uint32_t last_tick_us = 0;

void setup_axis(BLDCMotor& motor, BLDCDriver3PWM& driver, MagneticSensorSPI& encoder,
                SPIClass& bus, float voltage_limit, const char* name) {
  encoder.init(&bus);
  driver.pwm_frequency = kPwmHz;
  driver.voltage_power_supply = kSupplyV;
  driver.voltage_limit = voltage_limit;
  driver.init();
  motor.linkSensor(&encoder);
  motor.linkDriver(&driver);
  // The position/velocity loops run in gimbal_core; SimpleFOC applies Vq.
  motor.controller = MotionControlType::torque;
  motor.torque_controller = TorqueControlType::voltage;
  motor.voltage_limit = voltage_limit;
  motor.voltage_sensor_align = 3.0f;
  motor.init();
  const int ok = motor.initFOC();
  tfw::TextLine t;
  t.str("CAL [").str(name).str("]: initFOC ").str(ok ? "ok" : "FAILED")
      .str(", zero_electric_angle ").fixed(motor.zero_electric_angle, 4)
      .str(", direction ").i32(static_cast<int>(motor.sensor_direction));
  core.print_line(t.data());
}

float shaft_angle(const BLDCMotor& motor, MagneticSensorSPI& encoder) {
  return static_cast<float>(static_cast<int>(motor.sensor_direction)) * encoder.getAngle() -
         motor.sensor_offset;
}

float shaft_velocity(const BLDCMotor& motor, MagneticSensorSPI& encoder) {
  return static_cast<float>(static_cast<int>(motor.sensor_direction)) * encoder.getVelocity();
}

void apply(BLDCMotor& motor, int axis, const tfw::gimbal::TickOutput& o) {
  if (o.driven[axis] != driven[axis]) {
    if (o.driven[axis]) {
      motor.enable();
    } else {
      motor.disable();
    }
    driven[axis] = o.driven[axis];
  }
  motor.move(o.driven[axis] ? o.vq_v[axis] : 0.0f);
}

}  // namespace

void setup() {
  Serial.begin(115200);
  SPI.begin();
  SPI1.begin();
  if (!tfw::crc16_self_test()) {
    core.print_line("FATAL: CRC self-test failed, not starting");
    while (true) delay(1000);
  }
  {
    tfw::TextLine t;
    t.str("gimbal controller: feedback v").u32(GIMBAL_FEEDBACK_VERSION)
        .str(GIMBAL_FAULT_ISOLATED ? ", per-axis fault isolation" : ", whole-board halt");
    core.print_line(t.data());
  }
  setup_axis(motor_el, driver_el, encoder_el, SPI, 8.0f, "E");
  setup_axis(motor_az, driver_az, encoder_az, SPI1, 11.0f, "A");
  driven[0] = driven[1] = true;  // initFOC leaves both enabled
  core.print_line("READY");
  last_tick_us = micros();
}

void loop() {
  // Commands: non-blocking, applied on the next tick.
  uint8_t rx[64];
  size_t n = 0;
  while (Serial.available() > 0 && n < sizeof rx) rx[n++] = static_cast<uint8_t>(Serial.read());
  if (n > 0) core.on_rx(rx, n);

  const uint32_t now = micros();
  if (static_cast<uint32_t>(now - last_tick_us) < kTickUs) return;
  last_tick_us = now;

  motor_el.loopFOC();
  motor_az.loopFOC();
  const tfw::gimbal::AxisMeasurement meas[2] = {
      {shaft_angle(motor_el, encoder_el), shaft_velocity(motor_el, encoder_el)},
      {shaft_angle(motor_az, encoder_az), shaft_velocity(motor_az, encoder_az)}};
  const tfw::gimbal::TickOutput out = core.tick(now, meas);
  apply(motor_el, 0, out);
  apply(motor_az, 1, out);
}
