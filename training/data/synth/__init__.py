"""The realistic 4D synthesiser: subjects with identity and style, timing, deformation transfer, presets."""
