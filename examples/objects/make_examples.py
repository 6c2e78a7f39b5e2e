"""Writes the example meshes of examples/objects/ (this project's own shapes, metres, z up).

    python examples/objects/make_examples.py          # rewrites mug.obj, bowl.stl, bottle.obj, drawer_handle.obj

mug.obj     hollow cylinder (outer radius 3.4 cm, 8.5 cm tall, 4 mm wall, 6 mm floor) with a tube
            handle (5 mm tube on a 2.4 cm arc); two closed components, the handle ends sunk 2 mm
            into the wall (no boolean union needed)
bowl.stl    open bowl: 7 cm rim radius, 3.5 cm base radius, 5.5 cm tall, 5 mm wall (binary STL)
bottle.obj  solid bottle: 3 cm body radius, shoulder, 1.3 cm neck, 19.5 cm tall
drawer_handle.obj  hexagonal bar 8 cm long, 1.2 cm across: the handle mesh of drawer.xml
Every file is watertight, well under 200 KB.
"""

from __future__ import annotations

import os

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))


def _revolve(profile_rz: list[tuple[float, float]], sections: int = 32) -> trimesh.Trimesh:
    """Closed solid of revolution about z from a (radius, z) profile that starts and ends on the axis."""
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, np.float64), sections=sections)
    mesh.merge_vertices()
    assert mesh.is_watertight and mesh.volume > 0, "profile must be closed on the axis"
    return mesh


def _tube_arc(centre_xz, arc_radius, tube_radius, theta0, theta1, n_arc=24, n_ring=10) -> trimesh.Trimesh:
    """Closed tube swept along an arc in the xz plane (angles from +x towards +z), capped at both ends."""
    th = np.linspace(theta0, theta1, n_arc)
    ph = 2 * np.pi * np.arange(n_ring) / n_ring
    cx, cz = centre_xz
    centres = np.stack([cx + arc_radius * np.cos(th), np.zeros_like(th), cz + arc_radius * np.sin(th)], 1)
    radial = np.stack([np.cos(th), np.zeros_like(th), np.sin(th)], 1)        # in-plane, away from the arc centre
    side = np.array([0.0, 1.0, 0.0])
    ring = (np.cos(ph)[None, :, None] * radial[:, None, :] + np.sin(ph)[None, :, None] * side) * tube_radius
    verts = (centres[:, None, :] + ring).reshape(-1, 3)
    faces = []
    for i in range(n_arc - 1):
        for j in range(n_ring):
            a, b = i * n_ring + j, i * n_ring + (j + 1) % n_ring
            c, d = a + n_ring, b + n_ring
            faces += [[a, c, b], [b, c, d]]
    caps = [len(verts), len(verts) + 1]
    verts = np.vstack([verts, centres[0], centres[-1]])
    last = (n_arc - 1) * n_ring
    for j in range(n_ring):
        faces.append([caps[0], j, (j + 1) % n_ring])
        faces.append([caps[1], last + (j + 1) % n_ring, last + j])
    mesh = trimesh.Trimesh(verts, np.asarray(faces), process=True)
    if mesh.volume < 0:
        mesh.invert()
    assert mesh.is_watertight
    return mesh


def mug() -> trimesh.Trimesh:
    r, h, wall, floor = 0.034, 0.085, 0.004, 0.006
    body = _revolve([(0, 0), (r, 0), (r, h), (r - wall, h), (r - wall, floor), (0, floor)])
    # Arc centre 6 mm inside the wall; the ends sit at x = r - 2 mm (inside the 4 mm wall).
    arc_r = 0.024
    end = np.arccos(0.004 / arc_r)                 # arc_r * cos(end) = 4 mm: the end at x = r - 2 mm
    handle = _tube_arc((r - 0.006, h / 2), arc_r, 0.005, -end, end)
    return trimesh.util.concatenate([body, handle])


def bowl() -> trimesh.Trimesh:
    rb, rim, h, wall, floor = 0.035, 0.070, 0.055, 0.005, 0.006
    zs = np.linspace(0, h, 12)
    outer = [(rb + (rim - rb) * (z / h) ** 0.6, z) for z in zs]
    zi = np.linspace(h, floor, 12)
    inner = [(rb + (rim - rb) * (z / h) ** 0.6 - wall, z) for z in zi]
    return _revolve([(0, 0)] + outer + inner + [(0, floor)], sections=40)


def bottle() -> trimesh.Trimesh:
    return _revolve([(0, 0), (0.030, 0), (0.030, 0.120), (0.027, 0.138), (0.019, 0.152), (0.013, 0.162),
                     (0.013, 0.188), (0.015, 0.189), (0.015, 0.195), (0, 0.195)], sections=32)


def drawer_handle() -> trimesh.Trimesh:
    """Hexagonal bar along y, 8 cm long, 1.2 cm across flats-ish, centred on the origin."""
    ang = np.pi / 6 + np.pi / 3 * np.arange(6)
    ring = np.stack([0.006 * np.cos(ang), np.zeros(6), 0.006 * np.sin(ang)], 1)
    verts = np.vstack([ring + [0, -0.04, 0], ring + [0, 0.04, 0]])
    return trimesh.convex.convex_hull(verts)


def main() -> None:
    for name, mesh in [("mug.obj", mug()), ("bowl.stl", bowl()), ("bottle.obj", bottle()),
                       ("drawer_handle.obj", drawer_handle())]:
        path = os.path.join(HERE, name)
        mesh.export(path)
        print(f"{name}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces, "
              f"extents {np.round(mesh.extents * 100, 1)} cm, {os.path.getsize(path) // 1024} KB")


if __name__ == "__main__":
    main()
