// The size parser every size option uses (formats/cli.h).
#include <gtest/gtest.h>

#include "cli.h"

namespace {

TEST(ParseSize, AcceptsWxHWithinTheLimit) {
    uint32_t a = 0, b = 0;
    EXPECT_TRUE(slf::ParseSize("256x128", 65536, &a, &b));
    EXPECT_EQ(a, 256u);
    EXPECT_EQ(b, 128u);
    EXPECT_TRUE(slf::ParseSize("1X1", 1, &a, &b));
    EXPECT_TRUE(slf::ParseSize("64x64", 64, &a, &b));
}

TEST(ParseSize, RejectsEverythingElse) {
    uint32_t a = 7, b = 7;
    for (const char *s : {"", "x", "256", "256x", "x256", "0x4", "4x0", "65x4", "-1x4", "4x-1", "4x4x4", "4 x4",
                          "4x4 ", "+4x4", "4.0x4", "99999999999x4", "4y4"})
        EXPECT_FALSE(slf::ParseSize(s, 64, &a, &b)) << "'" << s << "'";
    EXPECT_EQ(a, 7u);  // untouched on failure
    EXPECT_EQ(b, 7u);
}

}  // namespace
