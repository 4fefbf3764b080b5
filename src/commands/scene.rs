//! `scene show NAME|FILE` and `scene list`: a preset (or a scene file) as
//! complete, commented TOML, to start a scene file from; the presets by
//! name.

use crate::core::sim::scene::PRESETS;
use crate::core::sim::scene_doc::commented_toml;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum Action {
    /// Print a preset (`scene list` names them) or a scene file as
    /// complete TOML, every field with a comment; `> my.toml` and edit it,
    /// then `--scene my.toml`.
    Show {
        /// A preset name or a scene TOML file.
        scene: String,
    },
    /// The presets, one per line with what they are.
    List,
}

/// One line on each preset.
fn about(name: &str) -> &'static str {
    match name {
        "single" => "the paper's single star, 35 px (3.9 MFD) from the fiber, 50 ms frames",
        "binary" => "a resolved companion 30 px away at 0.7 of the target's flux",
        "crossing" => "the fiber's straight path to the star runs over a reference spot",
        "fourier" => "single, behind the Fourier model of an AO loop (Strehl 0.5)",
        "long" => "an hour on single: parallactic rotation, a 0.3 λ/D offset, a receiver",
        "long-binary" => "long with an equal companion 5 MFD (45 px) away",
        _ => "",
    }
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    match &a.action {
        Action::Show { scene } => {
            crate::out!("{}", commented_toml(&crate::io::scene::load(scene)?)?)
        }
        Action::List => {
            for name in PRESETS {
                crate::outln!("{name:<11} {}", about(name));
            }
        }
    }
    Ok(())
}
