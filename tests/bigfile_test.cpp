// A sample file larger than 2 GiB is read completely (Linux caps one read()
// near 2 GiB; the readers loop). Heavy: about 2.2 GB of disk and 5 GB of
// memory for some seconds, so it runs only with SLF_BIG_TESTS=1 (.ci/run sets
// it for this test alone).
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <string>

#include "samples.h"

namespace {

TEST(BigFiles, SampleFileOver2GiBReadsCompletely) {
    if (!std::getenv("SLF_BIG_TESTS")) GTEST_SKIP() << "set SLF_BIG_TESTS=1 to run";
    slf::SampleFileHeader h;
    h.width = 8192;
    h.height = 8192;
    h.light.halfExtent[0] = h.light.halfExtent[1] = 0.5;
    // 2^31 / 28 bytes = 76.7 M records; take 80 M (2.24 GB).
    const uint64_t count = 80000000;
    std::vector<slf::SampleRecord> records(count);
    for (uint64_t i = 0; i < count; ++i)
        records[i] = {uint32_t(i % (uint64_t(h.width) * h.height)), float(i % 1000) * 1e-3f, 0.5f, 4.0f,
                      0.25f, -0.25f, (i % 3 == 0) ? 2.0f : slf::kUnoccluded};
    const char *tmp = std::getenv("TMPDIR");
    const std::string path = std::string(tmp ? tmp : "/tmp") + "/slf-big-" + std::to_string(getpid()) + ".slfs";
    slf::WriteSampleFile(path, h, records);
    EXPECT_EQ(std::filesystem::file_size(path), slf::kSampleHeaderSize + count * slf::kSampleRecordSize);
    records = {};
    slf::SampleFile back;
    try {
        back = slf::ReadSampleFile(path);
    } catch (...) {
        std::filesystem::remove(path);
        throw;
    }
    std::filesystem::remove(path);
    ASSERT_EQ(back.header.count, count);
    ASSERT_EQ(back.records.size(), count);
    for (uint64_t i : {uint64_t(0), uint64_t(76695844), uint64_t(76695845), count / 2, count - 1}) {
        const slf::SampleRecord &r = back.records[i];
        EXPECT_EQ(r.pixel, uint32_t(i % (uint64_t(h.width) * h.height))) << i;
        EXPECT_EQ(r.x1, float(i % 1000) * 1e-3f) << i;
        EXPECT_EQ(r.d2, (i % 3 == 0) ? 2.0f : slf::kUnoccluded) << i;
    }
}

}  // namespace
