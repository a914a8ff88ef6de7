// Firmware version of both images (lead and local), reported in HELLO_REPLY and PONG.
#pragma once

#include "panovine_protocol.h"

namespace panovine {
namespace node {

constexpr proto::FirmwareVersion kFirmwareVersion{0, 1, 0};

}  // namespace node
}  // namespace panovine
