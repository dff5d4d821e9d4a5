// Errors and message formatting shared by the formats library and the tools.
// Library code throws slf::Error with a complete message ("file: offset 0x40:
// what is wrong"); only a tool's main decides to print it and exit.
#pragma once

#include <cstdarg>
#include <stdexcept>
#include <string>

namespace slf {

class Error : public std::runtime_error {
  public:
    explicit Error(const std::string &message) : std::runtime_error(message) {}
};

// printf-style formatting with compile-time format checks.
std::string StringPrintf(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

[[noreturn]] void Fail(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

}  // namespace slf
