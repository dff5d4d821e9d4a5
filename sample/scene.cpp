#include "scene.h"

#include <sys/stat.h>

// toml++ 3.3 asserts (aborts) on some malformed input, such as "[" and a
// newline, that its parser reports as an error right after (found by fuzzing;
// kept in tests/data/fuzz/regressions/scene/). Disable its asserts without NDEBUG,
// which would turn them into optimizer assumptions.
#define TOML_ASSERT(expr) static_cast<void>(0)
#include <toml++/toml.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>
#include <set>
#include <sstream>

#include "error.h"

namespace slf {

size_t Scene::TriangleCount() const {
    size_t n = 0;
    for (const auto &m : meshes) n += m.triangles.size();
    return n;
}

void Scene::Bounds(Vec3 *lo, Vec3 *hi) const {
    *lo = {INFINITY, INFINITY, INFINITY};
    *hi = {-INFINITY, -INFINITY, -INFINITY};
    for (const auto &m : meshes)
        for (const Vec3 &v : m.vertices)
            for (int i = 0; i < 3; ++i) {
                (*lo)[i] = std::min((*lo)[i], v[i]);
                (*hi)[i] = std::max((*hi)[i], v[i]);
            }
    if (meshes.empty()) *lo = *hi = {0, 0, 0};
}

// ---- generators ----
namespace {
void AddQuad(TriangleMesh &m, Vec3 a, Vec3 b, Vec3 c, Vec3 d) {
    uint32_t base = uint32_t(m.vertices.size());
    for (const Vec3 &v : {a, b, c, d}) m.vertices.push_back(v);
    m.triangles.push_back({base, base + 1, base + 2});
    m.triangles.push_back({base, base + 2, base + 3});
}

void AddBox(TriangleMesh &m, Vec3 lo, Vec3 hi) {
    Vec3 p[8];
    for (int i = 0; i < 8; ++i) p[i] = {(i & 1) ? hi.x : lo.x, (i & 2) ? hi.y : lo.y, (i & 4) ? hi.z : lo.z};
    AddQuad(m, p[0], p[2], p[3], p[1]);  // bottom (z = lo), facing -z
    AddQuad(m, p[4], p[5], p[7], p[6]);  // top
    AddQuad(m, p[0], p[1], p[5], p[4]);  // y = lo
    AddQuad(m, p[2], p[6], p[7], p[3]);  // y = hi
    AddQuad(m, p[0], p[4], p[6], p[2]);  // x = lo
    AddQuad(m, p[1], p[3], p[7], p[5]);  // x = hi
}
}  // namespace

TriangleMesh MakePlane(Vec3 c, double sx, double sy) {
    TriangleMesh m;
    m.name = "plane";
    AddQuad(m, c + Vec3(-sx / 2, -sy / 2, 0), c + Vec3(sx / 2, -sy / 2, 0), c + Vec3(sx / 2, sy / 2, 0),
            c + Vec3(-sx / 2, sy / 2, 0));
    return m;
}

TriangleMesh MakeBox(Vec3 lo, Vec3 hi) {
    TriangleMesh m;
    m.name = "box";
    AddBox(m, lo, hi);
    return m;
}

TriangleMesh MakeGrid(Vec3 c, double sx, double sy, int bars, double barWidth, double thickness, bool alongX,
                      bool cross) {
    TriangleMesh m;
    m.name = "grid";
    const double z0 = c.z - thickness / 2, z1 = c.z + thickness / 2;
    auto addBars = [&](bool xDir) {
        const double span = xDir ? sy : sx;  // bars are spread across this extent
        for (int i = 0; i < bars; ++i) {
            double t = bars == 1 ? 0 : -span / 2 + barWidth / 2 + (span - barWidth) * i / (bars - 1);
            if (xDir)
                AddBox(m, {c.x - sx / 2, c.y + t - barWidth / 2, z0}, {c.x + sx / 2, c.y + t + barWidth / 2, z1});
            else
                AddBox(m, {c.x + t - barWidth / 2, c.y - sy / 2, z0}, {c.x + t + barWidth / 2, c.y + sy / 2, z1});
        }
    };
    addBars(alongX);
    if (cross) addBars(!alongX);
    return m;
}

double Uniform01(uint64_t x) {
    const double u = double(x) * 0x1p-64;  // round to nearest, then an exact scaling
    return u < 1 ? u : std::nextafter(1.0, 0.0);
}

namespace {
// One leaf centred at c, a rectangle of 2s x s with random orientation; seven
// draws, in this order (scenes/README.md, "leaves"): w1..w3 for the long axis
// a, w4..w6 for the helper r, w7 for the size. The reversed components are
// the order GCC evaluated the Vec3 constructor's arguments in when the draws
// were written inline, kept so that the shipped scenes keep their geometry.
void AddLeaf(TriangleMesh &m, Vec3 c, double leafSize, std::mt19937_64 &rng) {
    double w[7];
    for (double &x : w) x = Uniform01(rng);
    Vec3 a = Normalize(Vec3(w[2] - 0.5, w[1] - 0.5, w[0] - 0.5) + Vec3(1e-9, 0, 0));
    Vec3 r = Vec3(w[5] - 0.5, w[4] - 0.5, w[3] - 0.5);
    Vec3 b = Cross(a, r);
    if (Length(b) < 1e-6) b = Cross(a, Vec3(0, 0, 1));
    b = Normalize(b);
    double s = leafSize * (0.5 + w[6]);
    AddQuad(m, c - a * s - b * (s / 2), c + a * s - b * (s / 2), c + a * s + b * (s / 2), c - a * s + b * (s / 2));
}
}  // namespace

TriangleMesh MakeLeaves(Vec3 lo, Vec3 hi, int count, double leafSize, uint64_t seed) {
    TriangleMesh m;
    m.name = "leaves";
    std::mt19937_64 rng(seed);
    for (int i = 0; i < count; ++i) {
        const double u1 = Uniform01(rng), u2 = Uniform01(rng), u3 = Uniform01(rng);
        Vec3 c{lo.x + (hi.x - lo.x) * u1, lo.y + (hi.y - lo.y) * u2, lo.z + (hi.z - lo.z) * u3};
        AddLeaf(m, c, leafSize, rng);
    }
    return m;
}

namespace {
// Two unit vectors completing d (a unit vector) to a right-handed frame
// (e1, e2, d): e1 = normalize(d x h) with h = x unless |d.x| >= 0.9, then y.
void Frame(Vec3 d, Vec3 *e1, Vec3 *e2) {
    Vec3 h = std::fabs(d.x) < 0.9 ? Vec3(1, 0, 0) : Vec3(0, 1, 0);
    *e1 = Normalize(Cross(d, h));
    *e2 = Cross(d, *e1);
}

// A tapered tube from p (radius r0) to q (radius r1) with `sides` sides, the
// end at q closed by a fan, the one at p too when capStart.
void AddTube(TriangleMesh &m, Vec3 p, Vec3 q, double r0, double r1, int sides, bool capStart) {
    Vec3 e1, e2;
    Frame(Normalize(q - p), &e1, &e2);
    const uint32_t a = uint32_t(m.vertices.size()), b = a + uint32_t(sides);
    for (int ring = 0; ring < 2; ++ring)
        for (int j = 0; j < sides; ++j) {
            const double t = 2 * M_PI * j / sides;
            const Vec3 radial = e1 * std::cos(t) + e2 * std::sin(t);
            m.vertices.push_back(ring == 0 ? p + radial * r0 : q + radial * r1);
        }
    for (uint32_t j = 0; j < uint32_t(sides); ++j) {
        const uint32_t k = (j + 1) % uint32_t(sides);
        m.triangles.push_back({a + j, a + k, b + k});
        m.triangles.push_back({a + j, b + k, b + j});
    }
    for (uint32_t j = 1; j + 1 < uint32_t(sides); ++j) {
        m.triangles.push_back({b, b + j, b + j + 1});
        if (capStart) m.triangles.push_back({a, a + j + 1, a + j});
    }
}

struct TreeBuilder {
    const TreeParams &p;
    std::mt19937_64 rng;
    TriangleMesh &m;
    std::vector<std::pair<Vec3, double>> tips;  // terminal branch ends and lengths, in build order

    // The branch from `start` along unit `d`, of length `len` and start
    // radius `r0`, at depth `level` (0: the trunk), and everything above it.
    void Grow(Vec3 start, Vec3 d, double len, double r0, int level) {
        const Vec3 end = start + d * len;
        const double r1 = kTreeTaper * r0;
        AddTube(m, start, end, r0, r1, p.sides, level == 0);
        if (level == p.levels) {
            tips.push_back({end, len});
            return;
        }
        Vec3 e1, e2;
        Frame(d, &e1, &e2);
        const double phi0 = 2 * M_PI * Uniform01(rng);
        for (int k = 0; k < p.branches; ++k) {
            const double uTheta = Uniform01(rng), uPhi = Uniform01(rng), uLen = Uniform01(rng);
            const double theta = p.angleDegrees * (M_PI / 180) * (0.6 + 0.8 * uTheta);
            const double phi = phi0 + 2 * M_PI * (k + 0.5 * uPhi - 0.25) / p.branches;
            const Vec3 tilted = d * std::cos(theta) + (e1 * std::cos(phi) + e2 * std::sin(phi)) * std::sin(theta);
            const Vec3 child = Normalize(tilted + Vec3(0, 0, kTreeTropism));
            Grow(end, child, len * kTreeLengthRatio * (0.7 + 0.6 * uLen), kTreeChildRadius * r1, level + 1);
        }
    }
};
}  // namespace

size_t TreeTriangleCount(const TreeParams &p) {
    size_t segments = 0, n = 1;
    for (int level = 0; level <= p.levels; ++level, n *= size_t(p.branches)) segments += n;
    return segments * size_t(3 * p.sides - 2) + size_t(p.sides - 2) + 2 * size_t(p.leaves);
}

TriangleMesh MakeTree(const TreeParams &p) {
    TriangleMesh m;
    m.name = "tree";
    TreeBuilder tb{p, std::mt19937_64(p.seed), m, {}};
    const double trunk = p.height * (1 - kTreeLengthRatio) / (1 - std::pow(kTreeLengthRatio, p.levels + 1));
    tb.Grow(p.base, Vec3(0, 0, 1), trunk, p.radius, 0);
    for (int i = 0; i < p.leaves; ++i) {
        const auto &tip = tb.tips[size_t(i) % tb.tips.size()];
        Vec3 v;
        do {
            const double u1 = Uniform01(tb.rng), u2 = Uniform01(tb.rng), u3 = Uniform01(tb.rng);
            v = Vec3(2 * u1 - 1, 2 * u2 - 1, 2 * u3 - 1);
        } while (Dot(v, v) > 1);
        AddLeaf(m, tip.first + v * tip.second, p.leafSize, tb.rng);
    }
    return m;
}

TriangleMesh MakeTerrain(Vec3 c, double sx, double sy, int n, double curvature, double displacement,
                         double frequency, uint64_t seed) {
    TriangleMesh m;
    m.name = "terrain";
    std::mt19937_64 rng(seed);
    struct Wave { double cx, cy, phase; };
    Wave waves[kTerrainWaves];
    for (Wave &w : waves) {
        const double alpha = 2 * M_PI * Uniform01(rng);
        const double f = frequency * (0.5 + Uniform01(rng));
        w.phase = 2 * M_PI * Uniform01(rng);
        w.cx = 2 * M_PI * f * std::cos(alpha);
        w.cy = 2 * M_PI * f * std::sin(alpha);
    }
    m.vertices.reserve(size_t(n + 1) * size_t(n + 1));
    for (int j = 0; j <= n; ++j)
        for (int i = 0; i <= n; ++i) {
            const double X = sx * (double(i) / n - 0.5), Y = sy * (double(j) / n - 0.5);
            const double r2 = (2 * X / sx) * (2 * X / sx) + (2 * Y / sy) * (2 * Y / sy);
            double h = 0;
            for (const Wave &w : waves) h += std::sin(w.cx * X + w.cy * Y + w.phase);
            m.vertices.push_back({c.x + X, c.y + Y, c.z + curvature * (1 - r2) + displacement * h / kTerrainWaves});
        }
    m.triangles.reserve(2 * size_t(n) * size_t(n));
    const uint32_t row = uint32_t(n + 1);
    for (uint32_t j = 0; j < uint32_t(n); ++j)
        for (uint32_t i = 0; i < uint32_t(n); ++i) {
            const uint32_t v = j * row + i;
            m.triangles.push_back({v, v + 1, v + row + 1});
            m.triangles.push_back({v, v + row + 1, v + row});
        }
    return m;
}

size_t CleanMesh(TriangleMesh &mesh) {
    for (size_t i = 0; i < mesh.vertices.size(); ++i)
        if (!IsFinite(mesh.vertices[i])) Fail("%s: vertex %zu is not finite", mesh.name.c_str(), i);
    size_t before = mesh.triangles.size();
    std::vector<std::array<uint32_t, 3>> kept;
    kept.reserve(before);
    for (const auto &t : mesh.triangles) {
        if (t[0] >= mesh.vertices.size() || t[1] >= mesh.vertices.size() || t[2] >= mesh.vertices.size())
            Fail("%s: triangle refers to a missing vertex", mesh.name.c_str());
        Vec3 a = mesh.vertices[t[0]], b = mesh.vertices[t[1]], c = mesh.vertices[t[2]];
        Vec3 n = Cross(b - a, c - a);
        double scale = std::max({Length(b - a), Length(c - a), 1e-300});
        if (Length(n) > 1e-12 * scale * scale) kept.push_back(t);
    }
    mesh.triangles.swap(kept);
    return before - mesh.triangles.size();
}

// ---- TOML parsing ----
namespace {

class SceneParser {
  public:
    explicit SceneParser(std::string path) : path_(std::move(path)) {}

    [[noreturn]] void FailAt(const toml::node &node, const std::string &what) const {
        FailAtRegion(node.source(), what);
    }
    [[noreturn]] void FailAtRegion(const toml::source_region &src, const std::string &what) const {
        if (src.begin.line == 0) Fail("%s: %s", path_.c_str(), what.c_str());
        Fail("%s:%u:%u: %s", path_.c_str(), unsigned(src.begin.line), unsigned(src.begin.column), what.c_str());
    }

    // Rejects keys not in the allowed set, naming the first unknown one.
    void CheckKeys(const toml::table &t, const std::string &where, std::initializer_list<const char *> allowed) const {
        std::set<std::string> ok(allowed.begin(), allowed.end());
        for (auto &&[key, value] : t) {
            if (!ok.count(std::string(key.str()))) {
                std::string list;
                for (const char *a : allowed) list += std::string(list.empty() ? "" : ", ") + a;
                FailAtRegion(key.source(), StringPrintf("unknown key '%s' in %s (allowed: %s)",
                                                        std::string(key.str()).c_str(), where.c_str(), list.c_str()));
            }
        }
    }

    const toml::table &Table(const toml::table &parent, const char *key, const std::string &where) const {
        const toml::node *n = parent.get(key);
        if (!n) FailAtRegion(parent.source(), StringPrintf("%s: missing table [%s]", where.c_str(), key));
        if (!n->is_table()) FailAt(*n, StringPrintf("'%s' must be a table", key));
        return *n->as_table();
    }

    double Number(const toml::node &n, const char *key) const {
        if (auto v = n.value<double>()) {
            if (!std::isfinite(*v)) FailAt(n, StringPrintf("'%s' must be finite", key));
            return *v;
        }
        FailAt(n, StringPrintf("'%s' must be a number", key));
    }

    double GetNumber(const toml::table &t, const char *key, double fallback, bool required = false) const {
        const toml::node *n = t.get(key);
        if (!n) {
            if (required) FailAtRegion(t.source(), StringPrintf("missing key '%s'", key));
            return fallback;
        }
        return Number(*n, key);
    }

    double GetPositive(const toml::table &t, const char *key, double fallback, bool required = false) const {
        double v = GetNumber(t, key, fallback, required);
        if (!(v > 0)) FailAt(t.get(key) ? *t.get(key) : t, StringPrintf("'%s' must be > 0", key));
        return v;
    }

    int64_t GetInt(const toml::table &t, const char *key, int64_t fallback, int64_t lo, int64_t hi) const {
        const toml::node *n = t.get(key);
        if (!n) return fallback;
        auto v = n->value_exact<int64_t>();
        if (!v) FailAt(*n, StringPrintf("'%s' must be an integer", key));
        if (*v < lo || *v > hi) FailAt(*n, StringPrintf("'%s' = %lld out of range [%lld, %lld]", key, (long long)*v, (long long)lo, (long long)hi));
        return *v;
    }

    std::vector<double> Numbers(const toml::table &t, const char *key, size_t count, bool required,
                                std::vector<double> fallback) const {
        const toml::node *n = t.get(key);
        if (!n) {
            if (required) FailAtRegion(t.source(), StringPrintf("missing key '%s'", key));
            return fallback;
        }
        const toml::array *a = n->as_array();
        if (!a || a->size() != count) FailAt(*n, StringPrintf("'%s' must be an array of %zu numbers", key, count));
        std::vector<double> out;
        for (const toml::node &e : *a) out.push_back(Number(e, key));
        return out;
    }

    Vec3 GetVec3(const toml::table &t, const char *key, bool required, Vec3 fallback = {}) const {
        auto v = Numbers(t, key, 3, required, {fallback.x, fallback.y, fallback.z});
        return {v[0], v[1], v[2]};
    }

    std::string GetString(const toml::table &t, const char *key, const std::string &fallback,
                          std::initializer_list<const char *> choices) const {
        const toml::node *n = t.get(key);
        if (!n) return fallback;
        auto s = n->value<std::string>();
        if (!s) FailAt(*n, StringPrintf("'%s' must be a string", key));
        std::string list;
        for (const char *c : choices) {
            if (*s == c) return *s;
            list += std::string(list.empty() ? "" : ", ") + "\"" + c + "\"";
        }
        FailAt(*n, StringPrintf("'%s' = \"%s\"; expected one of %s", key, s->c_str(), list.c_str()));
    }

    // toml++ 3.3 reaches __builtin_unreachable (undefined behaviour) when it asks
    // whether U+00A1-U+0499, U+2C5E-U+3057 (but U+3000) or U+FB26-U+FEFE is
    // whitespace (tomlplusplus issue #295, fixed upstream after 3.4). It asks
    // outside comments, and inside strings too: when a bare value's look-ahead
    // runs on through a quote, and after a line-ending backslash in a """
    // string (found by fuzzing; kept in tests/data/fuzz/regressions/scene/).
    // Comments are only ever skipped. So before toml++ sees the text: no
    // non-ASCII outside comments and strings (a scene needs none there), and
    // none of those code points in strings.
    static bool TomlCannotClassify(uint32_t c) {
        return (c >= 0xA1 && c <= 0x499) || (c >= 0x2C5E && c <= 0x3057 && c != 0x3000) ||
               (c >= 0xFB26 && c <= 0xFEFE);
    }

    // The code point of the UTF-8 sequence at text[i], or 0 when it is not a
    // well-formed one (toml++ reports those itself).
    static uint32_t DecodeUtf8(const std::string &text, size_t i) {
        const auto byte = [&](size_t k) { return k < text.size() ? static_cast<unsigned char>(text[k]) : 0u; };
        const unsigned b0 = byte(i);
        const int length = b0 >= 0xF0 ? 4 : b0 >= 0xE0 ? 3 : b0 >= 0xC0 ? 2 : 0;
        if (length == 0) return 0;
        uint32_t c = b0 & (0x7Fu >> length);
        for (int k = 1; k < length; ++k) {
            const unsigned b = byte(i + k);
            if ((b & 0xC0) != 0x80) return 0;
            c = (c << 6) | (b & 0x3F);
        }
        return c;
    }

    void CheckNonAsciiOnlyInCommentsAndStrings(const std::string &text) const {
        enum { kNormal, kComment, kBasic, kLiteral, kMultiBasic, kMultiLiteral } state = kNormal;
        unsigned line = 1, column = 1;
        for (size_t i = 0; i < text.size(); ++i, ++column) {
            const char c = text[i];
            auto next = [&](const char *s) { return text.compare(i, std::strlen(s), s) == 0; };
            // A backslash skips the next character only when that is ASCII and
            // not a newline (\" and \\ are what matter): a non-ASCII one stays
            // checked, a line-ending one stays counted.
            auto escapesAsciiOnTheLine = [&](size_t k) {
                return k + 1 < text.size() && text[k + 1] != '\n' && static_cast<unsigned char>(text[k + 1]) < 0x80;
            };
            if (c == '\n') {
                ++line;
                column = 0;
                if (state == kComment || state == kBasic || state == kLiteral) state = kNormal;
                continue;
            }
            if (static_cast<unsigned char>(c) >= 0x80 && state != kNormal && state != kComment) {
                const uint32_t code = DecodeUtf8(text, i);
                if (TomlCannotClassify(code))
                    Fail("%s:%u:%u: character U+%04X in a string: the TOML library (toml++ 3.3) cannot parse "
                         "U+00A1-U+0499, U+2C5E-U+3057 or U+FB26-U+FEFE in strings safely (tomlplusplus issue "
                         "#295); write it as \\u%04X inside a \"...\" string",
                         path_.c_str(), line, column, unsigned(code), unsigned(code));
            }
            switch (state) {
                case kNormal:
                    if (static_cast<unsigned char>(c) >= 0x80)
                        Fail("%s:%u:%u: non-ASCII character outside a comment or string", path_.c_str(), line, column);
                    if (c == '#') state = kComment;
                    else if (next("\"\"\"")) state = kMultiBasic, i += 2, column += 2;
                    else if (next("'''")) state = kMultiLiteral, i += 2, column += 2;
                    else if (c == '"') state = kBasic;
                    else if (c == '\'') state = kLiteral;
                    break;
                case kComment: break;
                case kBasic:
                    if (c == '\\' && escapesAsciiOnTheLine(i)) ++i, ++column;
                    else if (c == '"') state = kNormal;
                    break;
                case kLiteral:
                    if (c == '\'') state = kNormal;
                    break;
                case kMultiBasic:
                    if (c == '\\' && escapesAsciiOnTheLine(i)) ++i, ++column;
                    else if (next("\"\"\"")) state = kNormal, i += 2, column += 2;
                    break;
                case kMultiLiteral:
                    if (next("'''")) state = kNormal, i += 2, column += 2;
                    break;
            }
        }
    }

    Scene Parse(const std::string &text) {
        CheckNonAsciiOnlyInCommentsAndStrings(text);
        toml::table root;
        try {
            root = toml::parse(text, path_);
        } catch (const toml::parse_error &e) {
            FailAtRegion(e.source(), std::string(e.description()));
        }
        Scene scene;
        scene.path = path_;
        CheckKeys(root, "the scene", {"seed", "camera", "light", "object"});
        scene.seed = uint64_t(GetInt(root, "seed", 1, 0, INT64_MAX));
        ParseCamera(Table(root, "camera", "scene"), scene.camera);
        ParseLight(Table(root, "light", "scene"), scene.light);
        const toml::node *objects = root.get("object");
        if (objects) {
            const toml::array *arr = objects->as_array();
            if (!arr) FailAt(*objects, "'object' must be an array of tables ([[object]])");
            int index = 0;
            for (const toml::node &o : *arr) {
                ++index;
                if (!o.is_table()) FailAt(o, "each [[object]] must be a table");
                scene.meshes.push_back(ParseObject(*o.as_table(), index, scene.seed));
            }
        }
        return scene;
    }

    void ParseCamera(const toml::table &t, Camera &c) {
        CheckKeys(t, "[camera]", {"position", "look_at", "up", "fov", "resolution"});
        c.position = GetVec3(t, "position", true);
        c.lookAt = GetVec3(t, "look_at", true);
        c.up = GetVec3(t, "up", false, {0, 0, 1});
        c.fovYDegrees = GetNumber(t, "fov", 40);
        if (!(c.fovYDegrees > 0 && c.fovYDegrees < 179)) FailAt(*t.get("fov"), "'fov' must be within (0, 179) degrees");
        if (Length(c.lookAt - c.position) == 0) FailAtRegion(t.source(), "camera position equals look_at");
        if (Length(Cross(c.lookAt - c.position, c.up)) < 1e-9 * Length(c.lookAt - c.position) * Length(c.up))
            FailAtRegion(t.source(), "camera 'up' is parallel to the viewing direction");
        if (const toml::node *r = t.get("resolution")) {
            const toml::array *a = r->as_array();
            if (!a || a->size() != 2) FailAt(*r, "'resolution' must be [width, height]");
            int64_t wh[2];
            for (int i = 0; i < 2; ++i) {
                auto v = (*a)[size_t(i)].value_exact<int64_t>();
                if (!v || *v < 1 || *v > kMaxImageSide) FailAt(*r, StringPrintf("'resolution' entries must be integers in [1, %u]", kMaxImageSide));
                wh[i] = *v;
            }
            if (uint64_t(wh[0]) * uint64_t(wh[1]) > kMaxPixels)
                FailAt(*r, StringPrintf("'resolution' %lldx%lld exceeds %llu pixels", (long long)wh[0],
                                        (long long)wh[1], (unsigned long long)kMaxPixels));
            c.width = uint32_t(wh[0]);
            c.height = uint32_t(wh[1]);
        }
    }

    void ParseLight(const toml::table &t, Light &l) {
        CheckKeys(t, "[light]", {"shape", "centre", "normal", "axis", "radius", "size", "profile", "sigma", "radiance"});
        std::string shape = GetString(t, "shape", "disc", {"disc", "rectangle"});
        l.shape = shape == "disc" ? LightShape::Disc : LightShape::Rectangle;
        l.centre = GetVec3(t, "centre", true);
        Vec3 n = GetVec3(t, "normal", true);
        if (Length(n) == 0) FailAt(*t.get("normal"), "light 'normal' must be non-zero");
        l.n = Normalize(n);
        Vec3 axis = GetVec3(t, "axis", false, std::fabs(l.n.x) < 0.9 ? Vec3(1, 0, 0) : Vec3(0, 1, 0));
        Vec3 e1 = axis - l.n * Dot(axis, l.n);  // project into the light plane
        if (Length(e1) < 1e-6 * std::max(Length(axis), 1e-300))
            FailAt(t.get("axis") ? *t.get("axis") : t, "light 'axis' is parallel to its normal");
        l.e1 = Normalize(e1);
        l.e2 = Cross(l.n, l.e1);
        if (l.shape == LightShape::Disc) {
            if (t.get("size")) FailAt(*t.get("size"), "a disc light takes 'radius', not 'size'");
            double r = GetPositive(t, "radius", 0, true);
            l.halfExtent[0] = l.halfExtent[1] = r;
        } else {
            if (t.get("radius")) FailAt(*t.get("radius"), "a rectangle light takes 'size', not 'radius'");
            auto s = Numbers(t, "size", 2, true, {});
            if (!(s[0] > 0 && s[1] > 0)) FailAt(*t.get("size"), "light 'size' entries must be > 0");
            l.halfExtent[0] = s[0] / 2;
            l.halfExtent[1] = s[1] / 2;
        }
        std::string profile = GetString(t, "profile", "gaussian", {"gaussian", "uniform"});
        l.profile = profile == "gaussian" ? LightProfile::Gaussian : LightProfile::Uniform;
        // The paper's light: two standard deviations within the radius.
        double defaultSigma = std::min(l.halfExtent[0], l.halfExtent[1]) / 2;
        if (l.profile == LightProfile::Gaussian) l.sigma = GetPositive(t, "sigma", defaultSigma);
        else if (t.get("sigma")) FailAt(*t.get("sigma"), "'sigma' applies only to profile = \"gaussian\"");
        else l.sigma = 0;
        l.radiance = GetNumber(t, "radiance", 1);
        if (l.radiance < 0) FailAt(*t.get("radiance"), "'radiance' must be >= 0");
        std::string problem = l.Validate();
        if (!problem.empty()) FailAtRegion(t.source(), problem);
    }

    TriangleMesh ParseObject(const toml::table &t, int index, uint64_t sceneSeed) {
        const std::string where = StringPrintf("object %d", index);
        const toml::node *typeNode = t.get("type");
        if (!typeNode) FailAtRegion(t.source(), where + ": missing key 'type'");
        std::string type = GetString(t, "type", "", {"plane", "box", "grid", "leaves", "tree", "terrain", "mesh"});
        TriangleMesh m;
        const auto common = {"type", "albedo", "translate", "rotate", "scale"};
        auto keys = [&](std::initializer_list<const char *> extra) {
            std::vector<const char *> all(common);
            all.insert(all.end(), extra.begin(), extra.end());
            std::set<std::string> ok(all.begin(), all.end());
            for (auto &&[key, value] : t)
                if (!ok.count(std::string(key.str()))) {
                    std::string list;
                    for (const char *a : all) list += std::string(list.empty() ? "" : ", ") + a;
                    FailAtRegion(key.source(), StringPrintf("unknown key '%s' in %s (type \"%s\"; allowed: %s)",
                                                            std::string(key.str()).c_str(), where.c_str(),
                                                            type.c_str(), list.c_str()));
                }
        };
        if (type == "plane") {
            keys({"centre", "size"});
            auto s = Numbers(t, "size", 2, true, {});
            m = MakePlane(GetVec3(t, "centre", false), s[0], s[1]);
        } else if (type == "box") {
            keys({"min", "max"});
            Vec3 lo = GetVec3(t, "min", true), hi = GetVec3(t, "max", true);
            if (!(hi.x > lo.x && hi.y > lo.y && hi.z > lo.z)) FailAtRegion(t.source(), where + ": box needs max > min");
            m = MakeBox(lo, hi);
        } else if (type == "grid") {
            keys({"centre", "size", "bars", "bar_width", "thickness", "direction"});
            auto s = Numbers(t, "size", 2, true, {});
            int bars = int(GetInt(t, "bars", 10, 1, 10000));
            double w = GetPositive(t, "bar_width", 0.05), th = GetPositive(t, "thickness", 0.02);
            std::string dir = GetString(t, "direction", "x", {"x", "y", "both"});
            m = MakeGrid(GetVec3(t, "centre", false), s[0], s[1], bars, w, th, dir != "y", dir == "both");
        } else if (type == "leaves") {
            keys({"min", "max", "count", "leaf_size", "seed"});
            Vec3 lo = GetVec3(t, "min", true), hi = GetVec3(t, "max", true);
            // 5 million leaves are 10 million triangles (about 1 GB of BVH).
            int count = int(GetInt(t, "count", 1000, 1, 5000000));
            uint64_t seed = uint64_t(GetInt(t, "seed", int64_t(sceneSeed + uint64_t(index)), 0, INT64_MAX));
            m = MakeLeaves(lo, hi, count, GetPositive(t, "leaf_size", 0.05), seed);
        } else if (type == "tree") {
            keys({"base", "height", "radius", "levels", "branches", "angle", "leaves", "leaf_size", "sides", "seed"});
            TreeParams p;
            p.base = GetVec3(t, "base", false);
            p.height = GetPositive(t, "height", 2);
            p.radius = GetPositive(t, "radius", 0.04 * p.height);
            // At most 55,987 segments (6 levels of 6) and 4 million leaf triangles.
            p.levels = int(GetInt(t, "levels", 4, 1, 6));
            p.branches = int(GetInt(t, "branches", 3, 2, 6));
            p.angleDegrees = GetPositive(t, "angle", 35);
            if (p.angleDegrees > 90) FailAt(*t.get("angle"), "'angle' must be within (0, 90] degrees");
            p.leaves = int(GetInt(t, "leaves", 20000, 0, 2000000));
            p.leafSize = GetPositive(t, "leaf_size", 0.01 * p.height);
            p.sides = int(GetInt(t, "sides", 8, 3, 16));
            p.seed = uint64_t(GetInt(t, "seed", int64_t(sceneSeed + uint64_t(index)), 0, INT64_MAX));
            m = MakeTree(p);
        } else if (type == "terrain") {
            keys({"centre", "size", "resolution", "curvature", "displacement", "frequency", "seed"});
            auto s = Numbers(t, "size", 2, true, {});
            if (!(s[0] > 0 && s[1] > 0)) FailAt(*t.get("size"), "terrain 'size' entries must be > 0");
            // 2048 cells a side are 8.4 million triangles.
            int n = int(GetInt(t, "resolution", 256, 1, 2048));
            double curvature = GetNumber(t, "curvature", 0);
            double displacement = GetNumber(t, "displacement", 0);
            if (displacement < 0) FailAt(*t.get("displacement"), "'displacement' must be >= 0");
            double frequency = GetPositive(t, "frequency", 1);
            uint64_t seed = uint64_t(GetInt(t, "seed", int64_t(sceneSeed + uint64_t(index)), 0, INT64_MAX));
            m = MakeTerrain(GetVec3(t, "centre", false), s[0], s[1], n, curvature, displacement, frequency, seed);
        } else {  // mesh
            keys({"file"});
            const toml::node *f = t.get("file");
            if (!f || !f->value<std::string>()) FailAtRegion(t.source(), where + ": mesh needs 'file' (a string)");
            std::string file = *f->value<std::string>();
            if (!file.empty() && file[0] != '/') {
                size_t slash = path_.find_last_of('/');
                if (slash != std::string::npos) file = path_.substr(0, slash + 1) + file;
            }
            try {
                m = ReadMeshFile(file);
            } catch (const Error &e) {
                FailAt(*f, e.what());
            }
        }
        m.name = StringPrintf("%s: %s (%s)", path_.c_str(), where.c_str(), type.c_str());
        Vec3 albedo = GetVec3(t, "albedo", false, {0.8, 0.8, 0.8});
        for (int i = 0; i < 3; ++i)
            if (albedo[i] < 0 || albedo[i] > 1) FailAt(*t.get("albedo"), "'albedo' entries must be within [0, 1]");
        m.albedo = albedo;
        ApplyTransform(t, m);
        try {
            CleanMesh(m);
        } catch (const Error &e) {
            FailAtRegion(t.source(), e.what());
        }
        if (m.triangles.empty()) FailAtRegion(t.source(), where + ": no non-degenerate triangles");
        return m;
    }

    // scale, then rotate about x, y, z (degrees), then translate.
    void ApplyTransform(const toml::table &t, TriangleMesh &m) {
        double s = t.get("scale") ? GetPositive(t, "scale", 1) : 1;
        Vec3 r = GetVec3(t, "rotate", false) * (M_PI / 180);
        Vec3 d = GetVec3(t, "translate", false);
        for (Vec3 &v : m.vertices) {
            Vec3 p = v * s;
            p = {p.x, p.y * std::cos(r.x) - p.z * std::sin(r.x), p.y * std::sin(r.x) + p.z * std::cos(r.x)};
            p = {p.x * std::cos(r.y) + p.z * std::sin(r.y), p.y, -p.x * std::sin(r.y) + p.z * std::cos(r.y)};
            p = {p.x * std::cos(r.z) - p.y * std::sin(r.z), p.x * std::sin(r.z) + p.y * std::cos(r.z), p.z};
            v = p + d;
        }
    }

  private:
    std::string path_;
};

}  // namespace

Scene ParseScene(const std::string &text, const std::string &path) { return SceneParser(path).Parse(text); }

Scene LoadScene(const std::string &path) {
    struct stat st {};
    if (stat(path.c_str(), &st) == 0 && S_ISDIR(st.st_mode)) Fail("%s: is a directory, not a scene file", path.c_str());
    std::ifstream in(path, std::ios::binary);
    if (!in) Fail("%s: cannot open scene file", path.c_str());
    std::stringstream ss;
    ss << in.rdbuf();
    return ParseScene(ss.str(), path);
}

}  // namespace slf
