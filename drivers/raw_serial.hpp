#pragma once
// A serial line set up raw for the angulation protocol, shared by the reader
// (SerialAngulationSource) and the sender (FdAngulationSender::openSerial).
#include <termios.h>

#include <string>

namespace carmd::drivers {

// The termios speed for `baud`; throws std::invalid_argument naming a rate termios lacks.
speed_t termiosSpeed(int baud);

// Raw 8N1, no flow control, VMIN = 1, VTIME = 0 (see the .cpp). Returns an error
// text naming the call that failed, empty on success.
std::string configureRawSerial(int fd, speed_t speed);

}  // namespace carmd::drivers
