//! `serve public|private --config FILE`: a TOML file of the flags'
//! settings, read before the command line, whose own flags then override
//! it. Each key is a flag's long name (`max-connections` or
//! `max_connections`); a string, number or date is that flag's value, a
//! boolean turns a switch on or off, an array gives a flag each of its
//! values. The values pass through the same parsers as the flags, so a
//! bad one is refused with the flag's own message.

use std::ffi::OsString;
use std::path::Path;

use clap::{ArgAction, Command, error::ErrorKind};

/// Largest configuration file read.
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// `args` with the settings of a `serve public|private` command's
/// `--config FILE` placed before its own flags; any other command line
/// unchanged.
pub fn expand(cmd: &Command, args: Vec<OsString>) -> Result<Vec<OsString>, clap::Error> {
    let Some(sub) = args.get(1..3).and_then(|s| {
        let (a, b) = (s[0].to_str()?, s[1].to_str()?);
        (a == "serve" && (b == "public" || b == "private")).then_some(b)
    }) else {
        return Ok(args);
    };
    let mut file = None;
    let mut it = args.iter().skip(3);
    while let Some(a) = it.next() {
        match a.to_str() {
            Some("--config") => file = it.next().cloned(),
            Some(s) if s.starts_with("--config=") => {
                file = Some(OsString::from(&s["--config=".len()..]))
            }
            _ => {}
        }
    }
    let Some(file) = file else {
        return Ok(args);
    };
    let serve = cmd
        .find_subcommand("serve")
        .and_then(|c| c.find_subcommand(sub))
        .ok_or_else(|| raw(format!("no serve {sub} command")))?;
    let flags = settings(serve, Path::new(&file), sub)?;
    let mut out = args[..3].to_vec();
    out.extend(flags);
    out.extend(args[3..].iter().cloned());
    Ok(out)
}

fn raw(message: String) -> clap::Error {
    clap::Error::raw(ErrorKind::InvalidValue, format!("{message}\n"))
}

/// The flags `file`'s settings stand for.
fn settings(serve: &Command, file: &Path, sub: &str) -> Result<Vec<OsString>, clap::Error> {
    let at = |m: String| raw(format!("{}: {m}", file.display()));
    let bytes = crypt3d_protocol::fsio::read_limited(file, "configuration file", MAX_CONFIG_BYTES)
        .map_err(|e| raw(e.to_string()))?;
    let text = String::from_utf8(bytes).map_err(|_| at("not UTF-8 text".into()))?;
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        at(format!(
            "not a TOML table of settings: {}",
            e.message().trim()
        ))
    })?;
    let names = || {
        serve
            .get_arguments()
            .filter_map(|a| a.get_long())
            .filter(|l| !matches!(*l, "config" | "help"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut flags = Vec::new();
    for (key, value) in &table {
        let long = key.replace('_', "-");
        let arg = serve
            .get_arguments()
            .find(|a| a.get_long() == Some(long.as_str()))
            .filter(|_| !matches!(long.as_str(), "config" | "help"))
            .ok_or_else(|| {
                at(format!(
                    "{key:?} is not a setting of serve {sub} (the settings are its flags' names: {})",
                    names()
                ))
            })?;
        let switch = matches!(arg.get_action(), ArgAction::SetTrue);
        let scalar = |v: &toml::Value| -> Result<String, clap::Error> {
            match v {
                toml::Value::String(s) => Ok(s.clone()),
                toml::Value::Integer(i) => Ok(i.to_string()),
                toml::Value::Float(f) => Ok(f.to_string()),
                toml::Value::Datetime(d) => Ok(d.to_string()),
                _ => Err(at(format!(
                    "{key}: give a string or a number (or an array of them)"
                ))),
            }
        };
        match value {
            toml::Value::Boolean(on) if switch => {
                if *on {
                    flags.push(OsString::from(format!("--{long}")));
                }
            }
            _ if switch => {
                return Err(at(format!("{key} is a switch: give true or false")));
            }
            toml::Value::Array(values) => {
                for v in values {
                    flags.push(OsString::from(format!("--{long}={}", scalar(v)?)));
                }
            }
            v => flags.push(OsString::from(format!("--{long}={}", scalar(v)?))),
        }
    }
    Ok(flags)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::panic)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    fn expanded(toml: &str, args: &[&str]) -> Result<Vec<String>, String> {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("c.toml");
        std::fs::write(&file, toml).unwrap();
        let mut argv: Vec<OsString> = vec!["3dcrypt".into()];
        argv.extend(
            args.iter()
                .map(|a| OsString::from(a.replace("FILE", &file.display().to_string()))),
        );
        expand(&crate::args::Cli::command(), argv)
            .map(|v| v.into_iter().map(|a| a.into_string().unwrap()).collect())
            .map_err(|e| e.to_string())
    }

    #[test]
    fn settings_go_before_the_flags_that_override_them() {
        let got = expanded(
            "dir = \"/srv/public\"\nmax_connections = 64\nlog-json = true\nqueue = [\"nats://a:4222\", \"nats://b:4222\"]\nretain-s = 3600.5\n",
            &["serve", "public", "--config", "FILE", "--listen", "0.0.0.0:8443"],
        )
        .unwrap();
        let want_start = ["3dcrypt", "serve", "public"];
        assert_eq!(&got[..3], &want_start);
        for flag in [
            "--dir=/srv/public",
            "--max-connections=64",
            "--log-json",
            "--queue=nats://a:4222",
            "--queue=nats://b:4222",
            "--retain-s=3600.5",
        ] {
            let at = got
                .iter()
                .position(|a| a == flag)
                .unwrap_or_else(|| panic!("{flag} in {got:?}"));
            assert!(at < got.iter().position(|a| a == "--listen").unwrap());
        }
        // Parsed, the command line's own flag wins over the file's.
        let m = crate::args::Cli::command()
            .try_get_matches_from(
                expanded(
                    "listen = \"127.0.0.1:1\"\ndir = \"d\"\n",
                    &[
                        "serve",
                        "public",
                        "--config",
                        "FILE",
                        "--listen",
                        "127.0.0.1:2",
                    ],
                )
                .unwrap(),
            )
            .unwrap();
        let (_, serve) = m.subcommand().unwrap();
        let (_, public) = serve.subcommand().unwrap();
        assert_eq!(public.get_one::<String>("listen").unwrap(), "127.0.0.1:2");
    }

    /// The example settings `deploy/` ships are read and parse as the
    /// flags they stand for.
    #[test]
    fn the_shipped_example_settings_parse() {
        for sub in ["public", "private"] {
            let file = format!("{}/../deploy/{sub}.toml", env!("CARGO_MANIFEST_DIR"));
            let argv: Vec<OsString> = ["3dcrypt", "serve", sub, "--config", &file]
                .iter()
                .map(OsString::from)
                .collect();
            let cmd = crate::args::Cli::command();
            let expanded = expand(&cmd, argv).unwrap();
            assert!(expanded.len() > 8, "{expanded:?}");
            let m = cmd.try_get_matches_from(expanded).unwrap();
            let (_, serve) = m.subcommand().unwrap();
            let (name, args) = serve.subcommand().unwrap();
            assert_eq!(name, sub);
            assert!(args.get_one::<String>("metrics_listen").is_some());
        }
    }

    #[test]
    fn bad_files_are_refused_naming_the_file_and_the_setting() {
        let e = expanded("dirr = \"x\"\n", &["serve", "public", "--config", "FILE"]).unwrap_err();
        assert!(
            e.contains("\"dirr\" is not a setting of serve public") && e.contains("c.toml"),
            "{e}"
        );
        assert!(e.contains("max-connections"), "{e}");
        let e = expanded(
            "public = \"https://x\"\n",
            &["serve", "public", "--config=FILE"],
        )
        .unwrap_err();
        assert!(e.contains("not a setting of serve public"), "{e}");
        let e = expanded("log-json = 1\n", &["serve", "private", "--config", "FILE"]).unwrap_err();
        assert!(e.contains("log-json is a switch"), "{e}");
        let e = expanded("[db]\nurl = 1\n", &["serve", "public", "--config", "FILE"]).unwrap_err();
        assert!(e.contains("give a string or a number"), "{e}");
        let e = expanded("dir = \n", &["serve", "public", "--config", "FILE"]).unwrap_err();
        assert!(e.contains("not a TOML table"), "{e}");
        let e = expanded(
            "config = \"other.toml\"\n",
            &["serve", "public", "--config", "FILE"],
        )
        .unwrap_err();
        assert!(e.contains("not a setting"), "{e}");
        // Other commands are left alone, a missing file is named.
        assert_eq!(
            expanded("", &["volumes", "--config", "FILE"])
                .unwrap()
                .len(),
            4
        );
        let e = expanded("", &["serve", "public", "--config", "/no/such.toml"]).unwrap_err();
        assert!(e.contains("/no/such.toml"), "{e}");
    }
}
