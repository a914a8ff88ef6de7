// Declarations (no code) of the Teensy 4 core API that firmware/lib/panovine_teensy and the two mains call,
// with the signatures of PaulStoffregen/cores teensy4/ (core_pins.h, HardwareSerial.h, usb_serial.h,
// Print.h, Stream.h). Used only by tests/test_firmware_cross.py, to compile the Arduino-side HAL without
// Teensyduino; a real build uses the core from PlatformIO's framework-arduinoteensy.
#pragma once

#include <stddef.h>
#include <stdint.h>

#define HIGH 1
#define LOW 0
#define INPUT 0
#define OUTPUT 1
#define SERIAL_8N1 0x00
#define E2END 0x437

extern "C" {
uint32_t micros(void);
void pinMode(uint8_t pin, uint8_t mode);
void digitalWrite(uint8_t pin, uint8_t val);
void analogWrite(uint8_t pin, int value);
uint32_t analogWriteRes(uint32_t bits);
void analogWriteFrequency(uint8_t pin, float frequency);
int analogRead(uint8_t pin);
void analogReadRes(unsigned int bits);
void analogReadAveraging(unsigned int num);
}
static inline uint32_t analogWriteResolution(uint32_t bits) { return analogWriteRes(bits); }
static inline void analogReadResolution(unsigned int bits) { analogReadRes(bits); }

class Print {
 public:
  virtual size_t write(uint8_t b) = 0;
  virtual size_t write(const uint8_t* buffer, size_t size);
};

class Stream : public Print {
 public:
  virtual int available() = 0;
  virtual int read() = 0;
  virtual int peek() = 0;
};

class HardwareSerial : public Stream {
 public:
  void begin(uint32_t baud, uint16_t format = 0);
  int available() override;
  int peek() override;
  size_t write(uint8_t c) override;
  int read() override;
  using Print::write;
  void transmitterEnable(uint8_t pin);
  int availableForWrite(void);
  void addMemoryForRead(void* buffer, size_t length);
  void addMemoryForWrite(void* buffer, size_t length);
};
extern HardwareSerial Serial1;

class usb_serial_class : public Stream {
 public:
  void begin(long);
  int available() override;
  int read() override;
  int peek() override;
  size_t write(uint8_t c) override;
  size_t write(const uint8_t* buffer, size_t size) override;
  int availableForWrite();
};
extern usb_serial_class Serial;
