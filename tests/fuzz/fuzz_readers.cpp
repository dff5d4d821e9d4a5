// libFuzzer harnesses for the readers of untrusted input: the sample file,
// the ray database, the receivers EXR and the scene parser. One source, one
// binary per target (FUZZ_TARGET selects the reader at compile time); see
// the Makefile's `fuzz` target. Every input must be rejected with slf::Error
// or accepted; anything else (a crash, a sanitizer report, another exception,
// a huge allocation) is a finding.
#include <sys/mman.h>
#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "exr.h"
#include "raydb.h"
#include "samples.h"
#include "scene.h"

namespace {

// The path-based readers read from a memory file holding the input.
std::string MemoryFile(const uint8_t *data, size_t size) {
    static int fd = memfd_create("fuzz-input", 0);
    if (fd < 0 || ftruncate(fd, 0) != 0 || pwrite(fd, data, size, 0) != ssize_t(size)) abort();
    return "/proc/self/fd/" + std::to_string(fd);
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    try {
#if FUZZ_TARGET == 1
        slf::SampleFile sf = slf::ReadSampleFile(MemoryFile(data, size));
        (void)sf;
#elif FUZZ_TARGET == 2
        auto db = slf::RayDatabase::FromBytes(std::vector<uint8_t>(data, data + size), "fuzz.raydb");
        // Walk every table the loader vouched for.
        const slf::RayDbHeader &h = db->Header();
        uint64_t sum = 0;
        for (uint64_t i = 0; i < h.count; ++i) sum += uint64_t(db->Records()[i].d1 > 0);
        for (uint64_t p = 0; p < uint64_t(h.width) * h.height; ++p)
            for (const uint32_t *it = db->OwnBegin(uint32_t(p)); it != db->OwnEnd(uint32_t(p)); ++it)
                sum += uint64_t(db->Records()[*it].d2 >= 0);
        if (sum > 2 * h.count + 1) abort();
#elif FUZZ_TARGET == 3
        slf::Receivers r = slf::ReadReceivers(MemoryFile(data, size));
        (void)r;
#elif FUZZ_TARGET == 4
        // Scenes may name mesh files; the fuzzer's are relative to a path
        // that does not exist, so no file outside the input is read.
        slf::Scene s = slf::ParseScene(std::string(reinterpret_cast<const char *>(data), size),
                                       "/nonexistent/fuzz.toml");
        (void)s;
#else
#error "FUZZ_TARGET must be 1..4"
#endif
    } catch (const slf::Error &) {
        // Rejected with a message: the expected outcome for bad input.
    }
    return 0;
}
