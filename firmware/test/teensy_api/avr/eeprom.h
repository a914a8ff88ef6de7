// Declarations of the Teensy 4 EEPROM-emulation calls used by the HAL (teensy4/avr/eeprom.h, which takes them
// from avr_functions.h); see Arduino.h here.
#pragma once

#include <stdint.h>

extern "C" {
uint8_t eeprom_read_byte(const uint8_t* addr);
void eeprom_read_block(void* buf, const void* addr, uint32_t len);
void eeprom_write_byte(uint8_t* addr, uint8_t value);
void eeprom_write_block(const void* buf, void* addr, uint32_t len);
}

#if defined(ARDUINO_TEENSY40)
#define E2END 0x437
#endif
