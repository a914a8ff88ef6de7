// Declarations of the Teensy 4 Wire API used by the HAL (PaulStoffregen/Wire WireIMXRT.h); see Arduino.h here.
#pragma once

#include "Arduino.h"

class TwoWire : public Stream {
 public:
  void begin();
  void setClock(uint32_t frequency);
  void beginTransmission(uint8_t address);
  uint8_t endTransmission(uint8_t sendStop);
  uint8_t endTransmission(void);
  uint8_t requestFrom(uint8_t address, uint8_t quantity);
  size_t write(uint8_t data) override;
  size_t write(const uint8_t* data, size_t quantity) override;
  int available(void) override;
  int read(void) override;
  int peek(void) override;
};
extern TwoWire Wire;
