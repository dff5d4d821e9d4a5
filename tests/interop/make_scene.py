#!/usr/bin/env python3
"""Writes one scene twice, for bin/sample (TOML) and for Mitsuba 3 (XML),
over the same OBJ meshes: a ground plane and two grids of thin bars at
different heights under a disc light (a small cousin of scenes/grids.toml).

    make_scene.py OUTDIR [--light disc|rectangle]

Both files reference OUTDIR/*.obj, so both tracers see the same triangles.
"""

import argparse
import math
import os


def box(cx, cy, cz, sx, sy, sz):
    """Vertices and triangles of an axis-aligned box (outward winding)."""
    v = [(cx + dx * sx / 2, cy + dy * sy / 2, cz + dz * sz / 2) for dz in (-1, 1) for dy in (-1, 1) for dx in (-1, 1)]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, tris


def grid(centre, size, bars, bar_width, thickness, direction, angle_deg):
    """Parallel bars across a square, rotated about z through its centre."""
    verts, tris = [], []
    for i in range(bars):
        offset = -size / 2 + (i + 0.5) * size / bars
        if direction == "x":
            v, t = box(0, offset, 0, size, bar_width, thickness)
        else:
            v, t = box(offset, 0, 0, bar_width, size, thickness)
        base = len(verts)
        verts += v
        tris += [(a + base, b + base, c + base) for a, b, c in t]
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    verts = [(centre[0] + c * x - s * y, centre[1] + s * x + c * y, centre[2] + z) for x, y, z in verts]
    return verts, tris


def write_obj(path, verts, tris):
    with open(path, "w") as f:
        f.write("# written by tests/interop/make_scene.py\n")
        for v in verts:
            f.write("v %.9g %.9g %.9g\n" % v)
        for t in tris:
            f.write("f %d %d %d\n" % (t[0] + 1, t[1] + 1, t[2] + 1))


CAMERA = dict(position=(0.0, -4.6, 5.6), look_at=(0.2, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov=38.0)
LIGHT_CENTRE = (0.3, 0.4, 4.0)
OBJECTS = [  # name, albedo, geometry
    ("ground", (0.75, 0.75, 0.72), ([(-7, -7, 0), (7, -7, 0), (7, 7, 0), (-7, 7, 0)], [(0, 1, 2), (0, 2, 3)])),
    ("low", (0.8, 0.3, 0.2), grid((-0.5, -0.3, 0.6), 2.4, 9, 0.07, 0.04, "x", 18.0)),
    ("high", (0.3, 0.35, 0.8), grid((0.6, 0.4, 1.6), 2.6, 7, 0.1, 0.04, "y", -25.0)),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("outdir")
    ap.add_argument("--light", choices=("disc", "rectangle"), default="disc")
    ap.add_argument("--resolution", type=int, default=128)
    a = ap.parse_args()
    os.makedirs(a.outdir, exist_ok=True)
    for name, _, (v, t) in OBJECTS:
        write_obj(os.path.join(a.outdir, name + ".obj"), v, t)
    vec = lambda v: "[%s]" % ", ".join("%.9g" % x for x in v)  # noqa: E731
    cam = CAMERA
    toml = ["# Twin of scene.xml (tests/interop/make_scene.py)", "[camera]",
            "position = %s" % vec(cam["position"]), "look_at = %s" % vec(cam["look_at"]),
            "up = %s" % vec(cam["up"]), "fov = %.9g" % cam["fov"],
            "resolution = [%d, %d]" % (a.resolution, a.resolution), "", "[light]",
            'shape = "%s"' % a.light, "centre = %s" % vec(LIGHT_CENTRE), "normal = [0.0, 0.0, -1.0]",
            "axis = [1.0, 0.0, 0.0]", 'profile = "uniform"', "radiance = 20.0"]
    toml.append("radius = 0.6" if a.light == "disc" else "size = [1.2, 0.8]")
    for name, albedo, _ in OBJECTS:
        toml += ["", "[[object]]", 'type = "mesh"', 'file = "%s.obj"' % name, "albedo = %s" % vec(albedo)]
    with open(os.path.join(a.outdir, "scene.toml"), "w") as f:
        f.write("\n".join(toml) + "\n")
    # Mitsuba: the emitter's local shape spans [-1, 1]^2 with normal +z;
    # rotating 180 degrees about x points it down and maps local y to -y,
    # the light frame e1 = x, e2 = n x e1 = -y of the TOML light.
    sx, sy = (0.6, 0.6) if a.light == "disc" else (0.6, 0.4)
    shape = "disk" if a.light == "disc" else "rectangle"
    xml = ['<scene version="3.0.0">', '    <default name="res" value="%d"/>' % a.resolution,
           '    <sensor type="perspective">', '        <float name="fov" value="%.9g"/>' % cam["fov"],
           '        <string name="fov_axis" value="y"/>', '        <transform name="to_world">',
           '            <lookat origin="%s" target="%s" up="%s"/>' % tuple(
               ", ".join("%.9g" % x for x in cam[k]) for k in ("position", "look_at", "up")),
           '        </transform>', '        <film type="hdrfilm">',
           '            <integer name="width" value="$res"/>', '            <integer name="height" value="$res"/>',
           '        </film>', '    </sensor>', '    <shape type="%s">' % shape, '        <transform name="to_world">',
           '            <scale x="%.9g" y="%.9g"/>' % (sx, sy), '            <rotate x="1" angle="180"/>',
           '            <translate x="%.9g" y="%.9g" z="%.9g"/>' % LIGHT_CENTRE, '        </transform>',
           '        <emitter type="area"><rgb name="radiance" value="20"/></emitter>', '    </shape>']
    for name, albedo, _ in OBJECTS:
        xml += ['    <shape type="obj">', '        <string name="filename" value="%s.obj"/>' % name,
                '        <bsdf type="diffuse"><rgb name="reflectance" value="%s"/></bsdf>'
                % ", ".join("%.9g" % x for x in albedo), '    </shape>']
    xml.append("</scene>")
    with open(os.path.join(a.outdir, "scene.xml"), "w") as f:
        f.write("\n".join(xml) + "\n")


if __name__ == "__main__":
    main()
