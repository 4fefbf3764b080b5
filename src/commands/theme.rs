//! `theme show NAME|FILE` and `theme list`: a theme's TOML as the interface
//! reads it (the built-ins are `themes/*.toml`, embedded), to start a theme
//! of one's own from; the themes found, built-in and the user's.

use crate::tui::theme::{BUILTIN, Theme, user_theme_dir};

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    #[command(subcommand)]
    pub action: Action,
}

#[derive(clap::Subcommand, Debug, Clone)]
pub enum Action {
    /// Print a theme's TOML (a name, built-in or in the user theme
    /// directory, or a file); `themes/default.toml` explains every key.
    Show {
        /// A theme name or a theme TOML file.
        theme: String,
    },
    /// The themes by name with their description, and where user themes go.
    List,
}

fn user_dir() -> Option<std::path::PathBuf> {
    let env = |k: &str| std::env::var(k).ok();
    user_theme_dir(env("XDG_CONFIG_HOME").as_deref(), env("HOME").as_deref())
}

pub fn run(a: &Args) -> anyhow::Result<()> {
    let dir = user_dir();
    match &a.action {
        Action::Show { theme } => {
            // The same lookup as --theme: it must load, then its text.
            Theme::load(theme, dir.as_deref(), false)?;
            let user_file = dir.as_ref().map(|d| d.join(format!("{theme}.toml")));
            let text = match user_file.filter(|f| f.is_file()) {
                Some(f) => std::fs::read_to_string(&f)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?,
                None => match BUILTIN.iter().find(|(n, _)| n == theme) {
                    Some((_, text)) => text.to_string(),
                    None => std::fs::read_to_string(theme)
                        .map_err(|e| anyhow::anyhow!("{theme}: {e}"))?,
                },
            };
            crate::out!("{text}");
        }
        Action::List => {
            for name in Theme::available(dir.as_deref()) {
                let t = Theme::load(&name, dir.as_deref(), false);
                let what = match &t {
                    Ok(t) => t.description.clone(),
                    Err(e) => format!("(cannot be read: {e})"),
                };
                let whence = if BUILTIN.iter().any(|(n, _)| *n == name)
                    && !dir
                        .as_ref()
                        .is_some_and(|d| d.join(format!("{name}.toml")).is_file())
                {
                    "built-in"
                } else {
                    "user"
                };
                crate::outln!("{name:<14} {whence:<9} {what}");
            }
            match &dir {
                Some(d) => crate::outln!("user themes: {}/NAME.toml", d.display()),
                None => {
                    crate::outln!("user themes: none (neither XDG_CONFIG_HOME nor HOME is set)")
                }
            }
        }
    }
    Ok(())
}
