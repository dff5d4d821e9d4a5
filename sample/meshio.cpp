// Mesh file reading through CGAL's polygon-soup readers. Kept in its own
// translation unit: CGAL headers are slow to compile.
#include <CGAL/Exact_predicates_inexact_constructions_kernel.h>
#include <CGAL/IO/polygon_soup_io.h>

#include <sys/stat.h>

#include <cerrno>
#include <cstring>

#include "error.h"
#include "scene.h"

namespace slf {

TriangleMesh ReadMeshFile(const std::string &path) {
    using Kernel = CGAL::Exact_predicates_inexact_constructions_kernel;
    struct stat st {};
    if (stat(path.c_str(), &st) != 0) Fail("%s: cannot open mesh file: %s", path.c_str(), strerror(errno));
    if (!S_ISREG(st.st_mode)) Fail("%s: not a regular file (a mesh must be an .obj, .ply, .off or .stl file)", path.c_str());
    std::vector<Kernel::Point_3> points;
    std::vector<std::vector<std::size_t>> polygons;
    bool ok = false;
    try {
        ok = CGAL::IO::read_polygon_soup(path, points, polygons, CGAL::parameters::verbose(false));
    } catch (const std::exception &e) {
        Fail("%s: cannot read mesh: %s", path.c_str(), e.what());
    }
    if (!ok) Fail("%s: cannot read mesh (CGAL reads .obj, .ply, .off, .stl; is the file well formed?)", path.c_str());
    TriangleMesh mesh;
    mesh.name = path;
    mesh.vertices.reserve(points.size());
    for (const auto &p : points) mesh.vertices.push_back({p.x(), p.y(), p.z()});
    for (size_t f = 0; f < polygons.size(); ++f) {
        const auto &poly = polygons[f];
        for (size_t idx : poly)
            if (idx >= points.size())
                Fail("%s: face %zu refers to vertex %zu of %zu", path.c_str(), f, idx, points.size());
        for (size_t k = 2; k < poly.size(); ++k)
            mesh.triangles.push_back({uint32_t(poly[0]), uint32_t(poly[k - 1]), uint32_t(poly[k])});
    }
    if (mesh.triangles.empty()) Fail("%s: mesh has no faces", path.c_str());
    return mesh;
}

}  // namespace slf
