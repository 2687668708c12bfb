// Host stub of the SimpleFOC 2.4 API used by firmware/gimbal (names and
// types as in the library). The stub motor is a toy plant so a host run of
// the sketch closes the loop: acceleration = 20 * Vq - 5 * velocity.
#pragma once

#include <Arduino.h>
#include <SPI.h>

enum MotionControlType : uint8_t {
  torque = 0x00,
  velocity = 0x01,
  angle = 0x02,
  velocity_openloop = 0x03,
  angle_openloop = 0x04,
  angle_nocascade = 0x05,
};

enum TorqueControlType : uint8_t { voltage = 0x00, dc_current = 0x01, foc_current = 0x02 };

enum Direction : int8_t { CW = 1, CCW = -1, UNKNOWN = 0 };

struct MagneticSensorSPIConfig_s {
  int spi_mode;
  long clock_speed;
  int bit_resolution;
  int angle_register;
  int data_start_bit;
  int command_rw_bit;
  int command_parity_bit;
};
extern MagneticSensorSPIConfig_s AS5048_SPI;

class Sensor {
 public:
  virtual ~Sensor() = default;
  virtual float getAngle() { return angle_; }
  virtual float getVelocity() { return velocity_; }
  virtual void update() {}
  // Stub plant state.
  float angle_ = 0.0f;
  float velocity_ = 0.0f;
};

class MagneticSensorSPI : public Sensor {
 public:
  MagneticSensorSPI(MagneticSensorSPIConfig_s config, int cs) : config_(config), cs_(cs) {}
  void init(SPIClass* spi = &SPI) { spi_ = spi; }

 private:
  MagneticSensorSPIConfig_s config_;
  int cs_;
  SPIClass* spi_ = nullptr;
};

class BLDCDriver {
 public:
  virtual ~BLDCDriver() = default;
  long pwm_frequency = 0;
  float voltage_power_supply = 12.0f;
  float voltage_limit = 0.0f;
  virtual int init() = 0;
  virtual void enable() {}
  virtual void disable() {}
};

class BLDCDriver3PWM : public BLDCDriver {
 public:
  BLDCDriver3PWM(int a, int b, int c, int en = -1) : a_(a), b_(b), c_(c), en_(en) {}
  int init() override { return 1; }

 private:
  int a_, b_, c_, en_;
};

struct DQVoltage_s {
  float d;
  float q;
};

class BLDCMotor {
 public:
  explicit BLDCMotor(int pole_pairs, float phase_resistance = 0.0f)
      : pole_pairs(pole_pairs), phase_resistance(phase_resistance) {}
  void linkSensor(Sensor* s) { sensor = s; }
  void linkDriver(BLDCDriver* d) { driver = d; }
  void init() {}
  int initFOC();
  void loopFOC();
  void move(float new_target);
  void enable() { enabled = 1; }
  void disable() { enabled = 0; }

  int pole_pairs;
  float phase_resistance;
  MotionControlType controller = MotionControlType::angle;
  TorqueControlType torque_controller = TorqueControlType::voltage;
  float voltage_limit = 12.0f;
  float velocity_limit = 20.0f;
  float voltage_sensor_align = 3.0f;
  float zero_electric_angle = 0.0f;
  Direction sensor_direction = Direction::UNKNOWN;
  float sensor_offset = 0.0f;
  float target = 0.0f;
  float shaft_angle = 0.0f;
  float shaft_velocity = 0.0f;
  DQVoltage_s voltage{0.0f, 0.0f};
  int enabled = 0;
  Sensor* sensor = nullptr;
  BLDCDriver* driver = nullptr;

 private:
  uint64_t last_us_ = 0;
};
