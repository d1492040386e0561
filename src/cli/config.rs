//! `ridgeline config`: show or check the configuration.

use std::path::PathBuf;

use anyhow::{Context as _, Result};
use serde::Serialize;

use super::{Context, Report};
use crate::files::outputs::FileUse;

/// Show or check the configuration.
#[derive(Debug, Clone, clap::Args)]
#[command(group(clap::ArgGroup::new("what").required(true).args(["print_default", "check"])))]
pub struct Args {
    /// Print the full documented default configuration.
    #[arg(long)]
    pub print_default: bool,
    /// Check a configuration file and print it with every default filled in.
    #[arg(long, value_name = "FILE")]
    pub check: Option<PathBuf>,
}

/// A configuration: the documented default, or a file checked, with
/// every default filled in.
#[derive(Debug, Serialize)]
pub struct Summary {
    /// The file checked (`--check`), none for the default.
    pub file: Option<PathBuf>,
    pub config: crate::config::Config,
    /// The text printed: TOML, the default's with its documentation.
    #[serde(skip)]
    text: String,
}

impl super::Command for Args {
    type Summary = Summary;

    fn files(&self, f: FileUse, _config: &crate::config::Config) -> Result<FileUse> {
        Ok(f.input_opt("--check", self.check.as_deref()))
    }

    fn run(self, _ctx: &Context) -> Result<Summary> {
        match self.check {
            None => Ok(Summary {
                file: None,
                config: crate::config::Config::default(),
                text: crate::config::Config::documented_default(),
            }),
            Some(path) => {
                let config = crate::config::Config::load(&path)?;
                let toml = toml::to_string(&config).context("printing the configuration")?;
                Ok(Summary {
                    text: format!("# {}: valid\n{toml}", path.display()),
                    file: Some(path),
                    config,
                })
            }
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl Report for Summary {}
