"""Catalog entries: round trip through object.toml and errors that name the field."""

import dataclasses

import numpy as np
import pytest

from radar_mjx.envs import catalog


def _entry(**kw):
    base = dict(name="mug", label="mug", shape="mug", role="movable", tags=("graspable", "pushable"),
                size_m=(0.09, 0.08, 0.1), mass_kg=0.2, com_m=(0.0, 0.0, 0.04), inertia_kgm2=(2e-4, 2e-4, 1e-4),
                grasp_width_m=0.07, foot_half_m=(0.02, 0.02, 0.001), collision_meshes=("collision_0.obj",),
                descriptor=(0.1, 0.2, 0.3), source={"file": "mug.obj", "unit": "mm", "scale": 0.001})
    base.update(kw)
    return catalog.CatalogObject(**base)


def _write_files(folder, entry):
    for name in [entry.visual_mesh, *entry.collision_meshes]:
        (folder / name).write_text("v 0 0 0\n")
    np.save(folder / entry.samples, np.zeros((4, 6), np.float32))


def test_round_trip_through_toml(tmp_path):
    e = _entry(tags=("container",), container=catalog.Container((0.03, 0.03), 0.005, 0.09),
               mass_kg=np.float64(0.2), grasp_width_m=np.float32(0.07).item())
    _write_files(tmp_path, e)
    catalog.save(e, tmp_path)
    back = catalog.load(tmp_path)
    assert back == e and back.container.inner_half_m == (0.03, 0.03)
    assert back.source["unit"] == "mm"


@pytest.mark.parametrize("field,value,words", [
    ("role", "flying", "role"), ("tags", ("edible",), "edible"), ("mass_kg", 0.0, "mass_kg"),
    ("size_m", (0.1, 0.0, 0.1), "size_m"), ("grasp_width_m", 0.0, "grasp_width_m"), ("name", "Mug!", "name"),
])
def test_bad_fields_are_named(field, value, words):
    with pytest.raises(catalog.CatalogError, match=words):
        _entry(**{field: value}).check("x/object.toml")


def test_missing_file_and_unknown_field_are_named(tmp_path):
    e = _entry()
    _write_files(tmp_path, e)
    catalog.save(e, tmp_path)
    (tmp_path / "collision_0.obj").unlink()
    with pytest.raises(catalog.CatalogError, match="collision_0.obj is missing"):
        catalog.load(tmp_path)
    (tmp_path / "object.toml").write_text(catalog.dumps(e) .replace("label =", "colour = \"red\"\nlabel =", 1))
    with pytest.raises(catalog.CatalogError, match="colour: unknown field"):
        catalog.load(tmp_path)


def test_find_searches_the_env_path_first(tmp_path, monkeypatch):
    e = _entry()
    folder = tmp_path / "mug"
    folder.mkdir()
    _write_files(folder, e)
    catalog.save(e, folder)
    monkeypatch.setenv("RADAR_MJX_OBJECTS", str(tmp_path))
    assert catalog.find("mug") == str(folder)
    with pytest.raises(KeyError, match="objects import"):
        catalog.find("teapot")
    assert dataclasses.replace(e, name="mug2") != e
