// Host stub of the SparkFun ICM-20948 library's DMP API used by
// firmware/airborne. The stub produces a level, stationary IMU at ~112 Hz.
#pragma once

#include <Arduino.h>
#include <SPI.h>

enum ICM_20948_Status_e {
  ICM_20948_Stat_Ok = 0,
  ICM_20948_Stat_Err,
  ICM_20948_Stat_FIFONoDataAvail,
  ICM_20948_Stat_FIFOMoreDataAvail,
};

enum inv_icm20948_sensor {
  INV_ICM20948_SENSOR_RAW_ACCELEROMETER = 0,
  INV_ICM20948_SENSOR_GAME_ROTATION_VECTOR = 1,
  INV_ICM20948_SENSOR_ORIENTATION = 2,
};

enum DMP_ODR_Registers { DMP_ODR_Reg_Accel = 0, DMP_ODR_Reg_Quat6 = 1, DMP_ODR_Reg_Quat9 = 2 };

constexpr uint16_t DMP_header_bitmap_Accel = 0x8000;
constexpr uint16_t DMP_header_bitmap_Quat6 = 0x0800;
constexpr uint16_t DMP_header_bitmap_Quat9 = 0x0400;

struct icm_20948_DMP_data_t {
  uint16_t header;
  struct {
    struct {
      int16_t X, Y, Z;
    } Data;
  } Raw_Accel;
  struct {
    struct {
      int32_t Q1, Q2, Q3;
      int16_t Accuracy;
    } Data;
  } Quat9;
};

class ICM_20948_SPI {
 public:
  ICM_20948_Status_e begin(uint8_t cs, SPIClass& spi = SPI, uint32_t freq = 7000000);
  ICM_20948_Status_e initializeDMP() { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e enableDMPSensor(inv_icm20948_sensor, bool = true) { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e setDMPODRrate(DMP_ODR_Registers, int) { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e enableFIFO(bool = true) { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e enableDMP(bool = true) { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e resetDMP() { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e resetFIFO() { return ICM_20948_Stat_Ok; }
  ICM_20948_Status_e readDMPdataFromFIFO(icm_20948_DMP_data_t* data);
  ICM_20948_Status_e status = ICM_20948_Stat_Ok;

 private:
  uint64_t next_us_ = 0;
};
