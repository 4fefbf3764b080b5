//! Scene files: a preset name or the path of a TOML file. The core parses
//! scenes from text; reading the file is the shell's, here.

use smfcouple_core::sim::scene::{PRESETS, Scene, SceneError};

/// A preset name or the path of a TOML file.
pub fn load(arg: &str) -> Result<Scene, SceneError> {
    if let Some(s) = Scene::preset(arg) {
        return Ok(s);
    }
    let text = std::fs::read_to_string(arg).map_err(|e| SceneError::Io {
        path: arg.to_string(),
        reason: if e.kind() == std::io::ErrorKind::NotFound {
            format!("no such file (and not a preset: {})", PRESETS.join(", "))
        } else {
            e.to_string()
        },
    })?;
    Scene::parse_named(&text, arg)
}
