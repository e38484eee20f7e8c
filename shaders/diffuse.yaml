# Opaque (diffuse) presets for pretraining: Principled BSDF parameters. A value is fixed;
# [lo, hi] is drawn uniformly once per object (per channel for colours). base_color is the
# diffuse albedo in Blender's scene-linear space; the mesh renderer of the pose stage draws the
# object with that albedo encoded to sRGB (nerfpose.spec.shaders.display_albedo).
# Pretraining on such objects with mesh renders stands in for MegaPose's generic training set
# (DESIGN §7): the colours are wide so the networks do not learn one colour as "the object".
# Opaque means no transmission and no metal: the family's rules refuse either (shaders.py).
family: diffuse
presets:
  matte_plastic:
    description: Matte (bead-blasted) plastic, any colour; a faint broad highlight.
    params:
      base_color: [[0.03, 0.8], [0.03, 0.8], [0.03, 0.8]]
      metallic: 0.0
      transmission: 0.0
      roughness: [0.6, 0.9]
      specular_ior_level: [0.3, 0.5]
  glossy_plastic:
    description: Injection-moulded glossy plastic; a sharp clear-coat highlight over the colour.
    params:
      base_color: [[0.03, 0.8], [0.03, 0.8], [0.03, 0.8]]
      metallic: 0.0
      transmission: 0.0
      roughness: [0.2, 0.4]
      specular_ior_level: 0.5
      coat_weight: [0.3, 0.7]
      coat_roughness: [0.02, 0.1]
  ceramic:
    description: Glazed ceramic (light, pastel colours); a smooth glaze over a rough body.
    params:
      base_color: [[0.35, 0.9], [0.35, 0.9], [0.35, 0.9]]
      metallic: 0.0
      transmission: 0.0
      roughness: [0.4, 0.6]
      specular_ior_level: 0.5
      coat_weight: [0.8, 1.0]
      coat_roughness: [0.0, 0.05]
