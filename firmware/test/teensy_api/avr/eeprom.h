// Declarations of the Teensy 4 EEPROM-emulation calls used by the HAL (teensy4/avr_functions.h); see Arduino.h.
#pragma once

#include <stdint.h>

extern "C" {
void eeprom_read_block(void* buf, const void* addr, uint32_t len);
void eeprom_write_block(const void* buf, void* addr, uint32_t len);
}
