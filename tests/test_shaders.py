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
        else:
            assert inputs["Metallic"] == 1.0 and "Transmission Weight" not in inputs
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
