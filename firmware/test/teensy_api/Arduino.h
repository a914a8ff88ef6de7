// Declarations (no code) of the Teensy 4 core API that firmware/lib/panovine_teensy and the two mains call,
// as PaulStoffregen/cores teensy4/ declares it at Teensyduino 1.62 (core_pins.h, HardwareSerial.h,
// usb_serial.h, Print.h, Stream.h, inplace_function.h). Used by tests/test_firmware_cross.py to compile the
// Arduino-side HAL and both mains without Teensyduino; tests/test_firmware_core.py compiles the same code
// against a real core checkout. Two things of the current core matter most, since code written for older
// cores breaks on them:
// - Serial1..8 are HardwareSerialIMXRT (since 1.59); HardwareSerial is an abstract base without
//   addMemoryForRead/Write() and transmitterEnable().
// - Arduino.h declares a global `namespace teensy` (inplace_function.h), so a using-directive that brings
//   another `teensy` into scope makes every `teensy::` ambiguous.
#pragma once

#include <stddef.h>
#include <stdint.h>

#define HIGH 1
#define LOW 0
#define INPUT 0
#define OUTPUT 1
#define SERIAL_8N1 0x00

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

// inplace_function.h: the core's own namespace at global scope.
namespace teensy {
template <typename Signature, size_t Capacity = 8, size_t Alignment = alignof(void*)>
class inplace_function;
}  // namespace teensy

class Print {
 public:
  virtual size_t write(uint8_t b) = 0;
  virtual size_t write(const uint8_t* buffer, size_t size);
  virtual int availableForWrite(void) { return 0; }
  virtual void flush() {}
};

class Stream : public Print {
 public:
  virtual int available() = 0;
  virtual int read() = 0;
  virtual int peek() = 0;
};

// An abstract base (for FlexIO and USB-host serial ports alike) since Teensyduino 1.59.
class HardwareSerial : public Stream {
 public:
  virtual void begin(uint32_t baud, uint16_t format = 0) = 0;
  virtual void end() = 0;
  int available() override = 0;
  int peek() override = 0;
  int read() override = 0;
  void flush() override = 0;
  int availableForWrite(void) override = 0;
  size_t write(uint8_t) override = 0;
  using Print::write;
  virtual operator bool() = 0;
};

// The type of Serial1..Serial8.
class HardwareSerialIMXRT : public HardwareSerial {
 public:
  void begin(uint32_t baud, uint16_t format = 0) override;
  void end(void) override;
  int available(void) override;
  int peek(void) override;
  void flush(void) override;
  size_t write(uint8_t c) override;
  int read(void) override;
  void transmitterEnable(uint8_t pin);
  int availableForWrite(void) override;
  void addMemoryForRead(void* buffer, size_t length);
  void addMemoryForWrite(void* buffer, size_t length);
  using Print::write;
  operator bool() override { return true; }
};
extern HardwareSerialIMXRT Serial1;

class usb_serial_class : public Stream {
 public:
  void begin(long);
  int available() override;
  int read() override;
  int peek() override;
  size_t write(uint8_t c) override;
  size_t write(const uint8_t* buffer, size_t size) override;
  int availableForWrite() override;
};
extern usb_serial_class Serial;
