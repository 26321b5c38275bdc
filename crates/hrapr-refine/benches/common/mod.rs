//! What the field benchmarks share: the demo room's field layout.

use hrapr_refine::field::FieldConfig;

/// The room demo's field: grids 16³/32³/64³ with 16 features over a room-sized box.
pub fn room_field_config() -> FieldConfig {
    FieldConfig {
        resolutions: vec![16, 32, 64],
        feature_dim: 16,
        bounds_min: [-3.0, -0.2, -3.0],
        bounds_max: [3.0, 2.8, 3.0],
        isotropic: false,
        background: false,
    }
}
