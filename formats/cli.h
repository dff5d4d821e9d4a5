// Command-line conventions shared by every tool (CLI11): --help prints to
// stdout and exits 0; a usage error names itself, points to --help and exits
// 2; an unknown option is named even when required arguments are missing too
// (CLI11 would report only the missing argument).
#pragma once

#include <CLI/CLI.hpp>

#include <cstdio>
#include <cstdlib>
#include <string>

namespace slf {

// Returns -1 if parsing succeeded (go on), else the exit status.
inline int ParseCommandLine(CLI::App &app, int argc, char **argv) {
    const std::string tool = app.get_name();
    try {
        app.parse(argc, argv);
        return -1;
    } catch (const CLI::CallForHelp &e) {
        return app.exit(e);
    } catch (const CLI::ParseError &e) {
        std::string message = e.what();
        for (int i = 1; i < argc; ++i) {
            std::string arg = argv[i];
            if (arg.size() < 2 || arg[0] != '-' || arg == "--") continue;
            char *end = nullptr;
            std::strtod(arg.c_str(), &end);
            if (end && *end == '\0') continue;  // a negative number, an option's value
            std::string name = arg.substr(0, arg.find('='));
            if (name.size() > 2 && name[1] != '-') name = name.substr(0, 2);  // -q5 style
            if (!app.get_option_no_throw(name)) {
                message = "unknown option " + name;
                break;
            }
        }
        fprintf(stderr, "%s: %s\nTry '%s --help'.\n", tool.c_str(), message.c_str(), tool.c_str());
        return 2;
    }
}

// Parses "AxB" (also "AXB") with 1 <= A, B <= maxSide, digits only: the
// form of every size option (sample --resolution).
inline bool ParseSize(const std::string &s, uint32_t maxSide, uint32_t *a, uint32_t *b) {
    const size_t x = s.find_first_of("xX");
    if (x == std::string::npos || x == 0 || x + 1 == s.size()) return false;
    uint64_t v[2] = {0, 0};
    const std::string part[2] = {s.substr(0, x), s.substr(x + 1)};
    for (int k = 0; k < 2; ++k) {
        if (part[k].size() > 9) return false;
        for (char c : part[k]) {
            if (c < '0' || c > '9') return false;
            v[k] = v[k] * 10 + uint64_t(c - '0');
        }
        if (v[k] < 1 || v[k] > maxSide) return false;
    }
    *a = uint32_t(v[0]);
    *b = uint32_t(v[1]);
    return true;
}

// A usage error found after parsing (contradictory or out-of-range options).
inline int UsageError(const CLI::App &app, const std::string &message) {
    fprintf(stderr, "%s: %s\nTry '%s --help'.\n", app.get_name().c_str(), message.c_str(), app.get_name().c_str());
    return 2;
}

}  // namespace slf
