//! Scenes the crate's unit tests share.

use crate::manifest::SceneManifest;
use crate::mesh::Scene;

/// A red floor of `subdivisions` squares a side under a small grey roof: shadows, and coloured
/// light bouncing.
pub(crate) fn floor_and_roof(subdivisions: u32) -> Scene {
    floor_under_roof(
        subdivisions,
        "red",
        "type = \"lambertian\"\nalbedo = [0.8, 0.3, 0.2]",
    )
}

/// A floor of `subdivisions` squares a side, of material `name` (`material`: its TOML body),
/// under a small grey roof (material `grey`).
pub(crate) fn floor_under_roof(subdivisions: u32, name: &str, material: &str) -> Scene {
    let manifest = format!(
        r#"
name = "floor-and-roof"
[[objects]]
name = "floor"
plane = {{ size = 4.0, subdivisions = {subdivisions} }}
material = "{name}"
[[objects]]
name = "roof"
plane = {{ size = 0.6 }}
translation = [0.0, 0.1, 0.0]
material = "grey"
[materials.{name}]
{material}
[materials.grey]
type = "lambertian"
albedo = [0.5, 0.5, 0.5]
"#
    );
    let manifest = SceneManifest::parse(&manifest, std::path::PathBuf::from("."), "t").unwrap();
    Scene::from_manifest(manifest).unwrap()
}
