"""Shader presets: files parse, draws stay in range, one draw per object, reused everywhere."""

import numpy as np
import pytest

from nerfpose.spec.shaders import ShaderError, load_preset_file, load_presets, principled_inputs


def test_presets_load_with_several_per_family():
    presets = load_presets()
    glass = [k for k in presets if k.startswith("glass/")]
    metal = [k for k in presets if k.startswith("metal/")]
    assert len(glass) >= 4 and len(metal) >= 4
    assert {"glass/clear", "glass/frosted", "glass/tinted", "metal/polished_steel", "metal/copper"} <= set(presets)


def test_draw_within_ranges_and_seeded():
    presets = load_presets()
    for key, preset in presets.items():
        a = preset.draw(np.random.default_rng(0))
        b = preset.draw(np.random.default_rng(0))
        assert a == b and a["preset"] == key
        for name, spec in preset.params.items():
            if name == "base_color":
                for v, ch in zip(a[name], spec):
                    lo, hi = (ch, ch) if not isinstance(ch, list) else ch
                    assert lo - 1e-6 <= v <= hi + 1e-6
            else:
                lo, hi = (spec, spec) if not isinstance(spec, list) else spec
                assert lo - 1e-6 <= a[name] <= hi + 1e-6
    tinted = presets["glass/tinted"]
    assert tinted.draw(np.random.default_rng(1)) != tinted.draw(np.random.default_rng(2))


def test_glass_transmits_and_metal_is_metallic():
    presets = load_presets()
    rng = np.random.default_rng(3)
    for key, preset in presets.items():
        inputs = principled_inputs(preset.draw(rng))
        if key.startswith("glass/"):
            assert inputs["Transmission Weight"] >= 0.9 and inputs["Metallic"] == 0
        elif key.startswith("metal/"):
            assert inputs["Metallic"] == 1.0 and "Transmission Weight" not in inputs
        else:
            assert key.startswith("diffuse/") and inputs["Metallic"] == 0 and inputs["Transmission Weight"] == 0
        assert len(inputs["Base Color"]) == 4


@pytest.mark.parametrize("body,message", [
    ("family: glass\npresets: {x: {params: {roughness: [0.5, 0.1]}}}", "presets.x.params.roughness: expected [lo, hi] with lo <= hi"),
    ("family: glass\npresets: {x: {params: {ior: 7}}}", "presets.x.params.ior: expected values in [1.0, 3.0]"),
    ("family: glass\npresets: {x: {params: {shininess: 1}}}", "presets.x.params.shininess: unknown parameter"),
    ("family: glass\npresets: {x: {params: {base_color: [1, 1]}}}", "presets.x.params.base_color: expected 3 channels"),
    ("presets: {}", "expected keys 'family' and 'presets'"),
])
def test_bad_preset_files_name_the_field(tmp_path, body, message):
    path = tmp_path / "bad.yaml"
    path.write_text(body)
    with pytest.raises(ShaderError, match=None) as exc:
        load_preset_file(path)
    assert message in str(exc.value) and str(path) in str(exc.value)


def test_diffuse_presets_draw_varied_opaque_colours():
    presets = load_presets()
    assert {"diffuse/matte_plastic", "diffuse/glossy_plastic", "diffuse/ceramic"} <= set(presets)
    matte = presets["diffuse/matte_plastic"]
    colours = np.array([matte.draw(np.random.default_rng(s))["base_color"] for s in range(20)])
    lo = np.array([ch[0] for ch in matte.params["base_color"]])
    hi = np.array([ch[1] for ch in matte.params["base_color"]])
    assert np.all(colours >= lo - 1e-6) and np.all(colours <= hi + 1e-6)
    assert colours.std(axis=0).min() > 0.1  # colours differ object to object, per channel


def test_display_albedo_is_srgb_of_the_drawn_base_colour_for_diffuse_only():
    from nerfpose.spec.shaders import display_albedo

    presets = load_presets()
    mat = presets["diffuse/ceramic"].draw(np.random.default_rng(4))
    # sRGB transfer written out independently (IEC 61966-2-1)
    lin = np.array(mat["base_color"])
    expect = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * lin ** (1 / 2.4) - 0.055)
    assert np.allclose(display_albedo(mat), expect, atol=1e-6)
    assert display_albedo({"preset": "diffuse/x", "base_color": [0.0, 0.5, 1.0]})[0] == 0.0
    assert display_albedo(presets["glass/clear"].draw(np.random.default_rng(0))) is None
    assert display_albedo(presets["metal/copper"].draw(np.random.default_rng(0))) is None
    assert display_albedo(None) is None


@pytest.mark.parametrize("params,message", [
    ("{base_color: [0.5, 0.5, 0.5], transmission: [0.0, 0.2]}", "presets.x.params.transmission: a diffuse (opaque) preset must have transmission 0"),
    ("{base_color: [0.5, 0.5, 0.5], metallic: 1.0}", "presets.x.params.metallic: a diffuse (opaque) preset must have metallic 0"),
    ("{roughness: 0.5}", "presets.x.params.base_color: a diffuse preset needs base_color"),
])
def test_diffuse_presets_must_be_opaque(tmp_path, params, message):
    path = tmp_path / "diffuse.yaml"
    path.write_text(f"family: diffuse\npresets: {{x: {{params: {params}}}}}")
    with pytest.raises(ShaderError) as exc:
        load_preset_file(path)
    assert message in str(exc.value) and str(path) in str(exc.value)
    # the same parameters are fine in a family without the opaque rule
    path.write_text(f"family: glass\npresets: {{x: {{params: {params}}}}}")
    assert "glass/x" in load_preset_file(path)


def test_manifest_accepts_diffuse_presets_and_names_unknown_ones(tmp_path):
    from conftest import smoke_data, write_manifest
    from nerfpose.spec.manifest import load_manifest
    from nerfpose.spec.schema import SchemaError

    data = smoke_data(objects=[{"id": 1, "mesh": {"procedural": "beaker"}, "shader": "diffuse/ceramic"}])
    assert load_manifest(write_manifest(tmp_path / "ok.yaml", data)).objects[0].shader == "diffuse/ceramic"
    data["objects"][0]["shader"] = "diffuse/rubber"
    with pytest.raises(SchemaError) as exc:
        load_manifest(write_manifest(tmp_path / "bad.yaml", data))
    assert "objects[0].shader" in str(exc.value) and "diffuse/rubber" in str(exc.value) and "diffuse/matte_plastic" in str(exc.value)
