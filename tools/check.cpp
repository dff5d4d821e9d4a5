// slf-check: a validator for writers of sample files, ray databases and
// receivers G-buffers (in the spirit of OpenEXR's exrcheck). It reads both
// files with the readers the stages use, then checks what only the pair
// shows (formats/consistency.h) and prints every finding with a summary.
#include "cli.h"

#include <algorithm>
#include <cstring>
#include <memory>

#include "consistency.h"
#include "error.h"
#include "exr.h"
#include "io.h"
#include "raydb.h"
#include "samples.h"

using namespace slf;

namespace {

struct Tally {
    int errors = 0, warnings = 0;
    // Errors go to stderr too, where scripts look for them.
    void Print(const char *level, const std::string &check, const std::string &text) {
        printf("%-7s %-15s %s\n", level, check.c_str(), text.c_str());
        if (std::strcmp(level, "ERROR") == 0) fprintf(stderr, "slf-check: %s\n", text.c_str());
    }
    void Add(const Finding &f) {
        const bool warning = !f.error && f.text.find("Warning:") != std::string::npos;
        errors += f.error;
        warnings += warning;
        Print(f.error ? "ERROR" : (warning ? "WARNING" : "ok"), f.check, f.text);
    }
};

// Whether the file starts with the ray database's magic number.
bool IsRayDatabase(const std::string &path) {
    FILE *f = fopen(path.c_str(), "rb");
    if (!f) return false;
    uint8_t magic[8] = {};
    const size_t n = fread(magic, 1, 8, f);
    fclose(f);
    return n == 8 && std::memcmp(magic, kRayDbMagic, 8) == 0;
}

}  // namespace

int main(int argc, char **argv) {
    CLI::App app{"usage: slf-check SAMPLES.slfs|DB.raydb RECEIVERS.exr\n\n"
                 "slf-check: checks a sample file (or a ray database) and its receivers G-buffer as\n"
                 "bin/builddb and bin/reconstruct read them, then what only the pair shows\n"
                 "(formats/SAMPLES.md section 10, \"Mistakes writers make\"):\n"
                 "  light        the two files describe the same light, in the same frame\n"
                 "  counts       image sizes; records per pixel; pixels without receivers\n"
                 "  positions    every record's receiver (x1, x2, d1) is its pixel's P in the\n"
                 "               light frame (within float rounding)\n"
                 "  tallies      every tally of own-only rays is of a pixel with a receiver\n"
                 "  footprint    footprint.U, .V against the spacing of neighbouring receivers\n"
                 "               (world units, not pixels)\n"
                 "  hits         rays crossing another ray's occluder hit are blocked there\n"
                 "               (d2 measured from the light)\n"
                 "  reached      records with d2 at their receiver's depth (no occluder hit)\n"
                 "  stratification  how neighbouring pixels' light points spread over the light\n"
                 "Prints one line per finding (ok, WARNING, ERROR) and a summary. Exit status: 0\n"
                 "when no check failed (warnings allowed), 1 when a file is unreadable or a\n"
                 "check failed, 2 on a usage error. bin/reconstruct refuses a pair that fails\n"
                 "positions, footprint or hits.",
                 "slf-check"};
    std::string recordsPath, rcPath;
    app.add_option("records", recordsPath, "Sample file (.slfs) or ray database (.raydb)")->required();
    app.add_option("receivers", rcPath, "Receivers G-buffer (OpenEXR)")->required();
    if (int status = ParseCommandLine(app, argc, argv); status >= 0) return status;
    Tally tally;
    try {
        SampleFile samples;
        std::unique_ptr<RayDatabase> db;
        Light recordsLight;
        uint32_t width = 0, height = 0;
        RecordSource records;
        if (recordsPath != "-" && IsRayDatabase(recordsPath)) {
            db = RayDatabase::Load(recordsPath);
            const RayDbHeader &h = db->Header();
            recordsLight = h.light, width = h.width, height = h.height;
            records = RecordsOf(*db, recordsPath);
            tally.Print("ok", "read", StringPrintf("%s: ray database, %ux%u, %llu records (%llu indexed)",
                                                   recordsPath.c_str(), width, height,
                                                   (unsigned long long)h.count,
                                                   (unsigned long long)h.indexedCount));
        } else {
            samples = ReadSampleFile(recordsPath);
            recordsLight = samples.header.light, width = samples.header.width, height = samples.header.height;
            records = RecordsOf(samples, DisplayName(recordsPath, true));
            tally.Print("ok", "read", StringPrintf("%s: sample file, %ux%u, %zu records", records.name.c_str(),
                                                   width, height, samples.records.size()));
        }
        Receivers rc = ReadReceivers(rcPath);
        uint64_t receivers = 0;
        for (size_t i = 0; i < rc.mask.size(); ++i) receivers += rc.Hit(i);
        tally.Print("ok", "read",
                    StringPrintf("%s: receivers G-buffer, %ux%u, %llu receivers", rcPath.c_str(), rc.width,
                                 rc.height, (unsigned long long)receivers));
        if (width != rc.width || height != rc.height) {
            tally.Add({true, "counts",
                       StringPrintf("%s is for a %ux%u image but %s is %ux%u", records.name.c_str(), width,
                                    height, rcPath.c_str(), rc.width, rc.height)});
            printf("slf-check: %d error(s), %d warning(s); the other checks need equal sizes\n", tally.errors,
                   tally.warnings);
            return 1;
        }
        if (!SameLight(recordsLight, rc.light)) {
            const std::string why = LightDifference(recordsLight, rc.light);
            tally.Add({true, "light",
                       StringPrintf("%s and %s describe different lights%s%s: %s; %s", records.name.c_str(),
                                    rcPath.c_str(), why.empty() ? "" : ", ", why.c_str(),
                                    Describe(recordsLight).c_str(), Describe(rc.light).c_str())});
            printf("slf-check: %d error(s), %d warning(s); the other checks need one light\n", tally.errors,
                   tally.warnings);
            return 1;
        }
        tally.Add({false, "light", "both files describe the same light: " + Describe(rc.light)});
        // Own-only rays counted per pixel (SAMPLES.md 2.6).
        const OwnTally *tallies = db ? db->Tallies() : samples.tallies.data();
        const uint64_t tallyCount = db ? db->TallyCount() : samples.tallies.size();
        // Counts per pixel: records and tallied rays.
        std::vector<uint64_t> perPixel(uint64_t(width) * height, 0);
        uint64_t occluded = 0, reached = 0;
        for (uint64_t k = 0; k < records.count; ++k) {
            const SampleRecord r = records.get(k);
            ++perPixel[r.pixel];
            if (r.d2 >= 0 && ReachedReceiver(r.d2, r.d1)) ++reached;
            else occluded += r.d2 >= 0;
        }
        for (uint64_t k = 0; k < tallyCount; ++k) perPixel[tallies[k].pixel] += tallies[k].rays;
        uint64_t casting = 0, silent = 0;
        std::vector<uint64_t> counts;
        for (size_t i = 0; i < perPixel.size(); ++i) {
            if (perPixel[i] > 0) ++casting, counts.push_back(perPixel[i]);
            else if (rc.Hit(i)) ++silent;
        }
        std::string spread = "no pixel casts a ray";
        if (!counts.empty()) {
            std::sort(counts.begin(), counts.end());
            spread = StringPrintf("%llu / %llu / %llu rays per casting pixel (min / median / max%s)",
                                  (unsigned long long)counts.front(), (unsigned long long)counts[counts.size() / 2],
                                  (unsigned long long)counts.back(), tallyCount ? ", tallied rays included" : "");
        }
        tally.Add({false, "counts",
                   StringPrintf("%llu of %llu receivers cast rays; %s; %.1f%% of the records blocked by an "
                                "occluder%s",
                                (unsigned long long)casting, (unsigned long long)receivers, spread.c_str(),
                                records.count ? 100.0 * double(occluded) / double(records.count) : 0.0,
                                silent ? StringPrintf("; Warning: %llu receivers cast no ray (reconstruct "
                                                      "estimates them from their neighbours' rays alone)",
                                                      (unsigned long long)silent)
                                             .c_str()
                                       : "")});
        tally.Add({false, "reached",
                   reached ? StringPrintf("%llu records have d2 = d1: they reached their "
                                          "receiver and are read as unblocked, not as occluder hits "
                                          "(SAMPLES.md section 4)",
                                          (unsigned long long)reached)
                           : std::string("no record has d2 at its receiver's depth")});
        std::vector<Finding> positions = CheckRecordPositions(records, rc, rcPath);
        if (positions.empty())
            positions.push_back({false, "positions",
                                 StringPrintf("all %llu records were cast from their pixel's receiver (P in the "
                                              "light frame)",
                                              (unsigned long long)records.count)});
        for (const Finding &f : positions) tally.Add(f);
        {
            const uint64_t n = tallyCount;
            uint64_t rays = 0, orphans = 0, first = 0;
            for (uint64_t k = 0; k < n; ++k) {
                rays += tallies[k].rays;
                if (!rc.Hit(tallies[k].pixel) && orphans++ == 0) first = k;
            }
            if (orphans)
                tally.Add({true, "tallies",
                           StringPrintf("%llu of %llu tallies are of pixels without a receiver, the first tally %llu "
                                        "of pixel (%u, %u)",
                                        (unsigned long long)orphans, (unsigned long long)n,
                                        (unsigned long long)first, tallies[first].pixel % width,
                                        tallies[first].pixel / width)});
            else
                tally.Add({false, "tallies",
                           n ? StringPrintf("%llu tallies of %llu own-only rays, each of a pixel with a receiver",
                                            (unsigned long long)n, (unsigned long long)rays)
                             : std::string("no tallied own-only rays")});
        }
        for (const Finding &f : CheckFootprints(rc, rcPath)) tally.Add(f);
        for (const Finding &f : CheckHitConsistency(records, rc)) tally.Add(f);
        for (const Finding &f : CheckStratification(records, rc)) tally.Add(f);
    } catch (const std::exception &e) {
        tally.Print("ERROR", "read", e.what());
        printf("slf-check: the files could not be read\n");
        return 1;
    }
    printf("slf-check: %d error(s), %d warning(s)%s\n", tally.errors, tally.warnings,
           tally.errors ? "; bin/reconstruct refuses this pair" : "");
    return tally.errors ? 1 : 0;
}
