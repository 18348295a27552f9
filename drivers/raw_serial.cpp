#include "drivers/raw_serial.hpp"

#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace carmd::drivers {

speed_t termiosSpeed(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 500000: return B500000;
    case 921600: return B921600;
    case 1000000: return B1000000;
    case 2000000: return B2000000;
    case 3000000: return B3000000;
    case 4000000: return B4000000;
    default:
      throw std::invalid_argument("angulation serial baud rate " + std::to_string(baud) +
                                  " is not one termios supports (9600 ... 4000000)");
  }
}

// Raw 8N1, no flow control. VMIN = 1, VTIME = 0: on our O_NONBLOCK descriptor a read
// with nothing there fails with EAGAIN, so a read of 0 bytes means hang-up (with
// VMIN = 0 the tty layer returns 0 for "no data" too). poll does the waiting.
std::string configureRawSerial(int fd, speed_t speed) {
  termios tio{};
  if (tcgetattr(fd, &tio) != 0) return std::string("tcgetattr: ") + std::strerror(errno);
  cfmakeraw(&tio);
  tio.c_cflag &= ~static_cast<tcflag_t>(CSIZE | PARENB | CSTOPB | CRTSCTS);
  tio.c_cflag |= CS8 | CLOCAL | CREAD;
  tio.c_iflag &= ~static_cast<tcflag_t>(IXON | IXOFF | IXANY);
  tio.c_cc[VMIN] = 1;
  tio.c_cc[VTIME] = 0;
  if (cfsetispeed(&tio, speed) != 0 || cfsetospeed(&tio, speed) != 0)
    return std::string("cfsetspeed: ") + std::strerror(errno);
  if (tcsetattr(fd, TCSANOW, &tio) != 0) return std::string("tcsetattr: ") + std::strerror(errno);
  return {};
}

}  // namespace carmd::drivers
