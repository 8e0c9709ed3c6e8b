//! `gcs param list|get|set|save|load|diff`: the parameter protocol over a session, checked
//! against the parameter table before anything is sent.

use super::out::{exit, read_text, write_text, Out};
use crate::json::Json;
use crate::services::param::{fmt_value, same_value, type_of};
use crate::services::{ParamDownload, ParamGet, ParamSetService, ParamValue, Target};
use crate::session::Session;
use clap::Subcommand;
use params::ParamSet;
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum ParamCmd {
    /// Every parameter with its value and unit (* marks a value that is not the default).
    List,
    Get {
        name: String,
    },
    /// Set a parameter after checking it against the table's range.
    Set {
        name: String,
        #[arg(allow_negative_numbers = true)]
        value: f64,
        /// Send even if our own range check refuses it (to see the vehicle's answer).
        #[arg(long)]
        force: bool,
    },
    /// Save the vehicle's parameters to a TOML file.
    Save {
        file: PathBuf,
    },
    /// Set the parameters a TOML file names, where they differ from the vehicle's.
    Load {
        file: PathBuf,
    },
    /// Show where the vehicle differs from a TOML file (exit 1 if it does, like diff).
    Diff {
        file: PathBuf,
    },
}

/// (name, vehicle value, file value): one difference between the vehicle and a file.
type Difference = (String, Option<f64>, f64);

/// Checks that need no vehicle: our range check on `set`, the file of `load` and `diff`.
pub(crate) fn check(out: &Out, cmd: &ParamCmd) -> Result<(), u8> {
    match cmd {
        ParamCmd::Set {
            name,
            value,
            force: false,
        } => {
            let refusal = match params::def(name) {
                None => Some(format!("no parameter named {name} in the table")),
                Some(d) => d.check(*value).err().map(|e| e.to_string()),
            };
            match refusal {
                None => Ok(()),
                Some(why) => Err(out.fail(
                    exit::REFUSED,
                    format!("{why}: not sent (--force sends it anyway)"),
                    Json::obj([
                        ("name", Json::from(name.as_str())),
                        ("value", Json::from(*value)),
                        ("sent", Json::from(false)),
                    ]),
                )),
            }
        }
        ParamCmd::Load { file } | ParamCmd::Diff { file } => read_text(file)
            .and_then(|t| ParamSet::from_toml(&t).map_err(|e| format!("{}: {e}", file.display())))
            .map(|_| ())
            .map_err(|e| {
                out.fail(
                    exit::REFUSED,
                    e,
                    Json::obj([("file", Json::from(file.display().to_string()))]),
                )
            }),
        _ => Ok(()),
    }
}

pub(crate) async fn run(s: &mut Session, out: &Out, target: Target, cmd: &ParamCmd) -> u8 {
    let done = match cmd {
        ParamCmd::List => list(s, out, target).await,
        ParamCmd::Get { name } => get(s, out, target, name).await,
        ParamCmd::Set { name, value, .. } => set(s, out, target, name, *value).await,
        ParamCmd::Save { file } => save(s, out, target, file).await,
        ParamCmd::Diff { file } => diff(s, out, target, file).await,
        ParamCmd::Load { file } => load(s, out, target, file).await,
    };
    done.unwrap_or_else(|code| code)
}

fn param_json(p: &ParamValue) -> Json {
    let def = params::def(&p.name);
    Json::obj([
        ("name", Json::from(p.name.as_str())),
        ("value", Json::from(p.value)),
        ("unit", Json::from(def.map(|d| d.unit))),
        ("default", Json::from(def.map(|d| d.default))),
        ("min", Json::from(def.map(|d| d.min))),
        ("max", Json::from(def.map(|d| d.max))),
    ])
}

fn param_line(p: &ParamValue) -> String {
    let def = params::def(&p.name);
    let changed = def.is_some_and(|d| !same_value(p.param_type, d.default, p.value));
    format!(
        "{}{} = {} {}",
        if changed { "*" } else { " " },
        p.name,
        fmt_value(p.value),
        def.map_or("", |d| d.unit)
    )
}

async fn download_params(
    s: &mut Session,
    out: &Out,
    target: Target,
) -> Result<Vec<ParamValue>, u8> {
    let mut dl = ParamDownload::new(target);
    s.run(&mut dl)
        .await
        .map_err(|e| out.service_error("param list", &e))
}

/// Names set in a parameter file and their values (checked against the table).
fn param_file(path: &Path) -> Result<Vec<(String, f64)>, String> {
    let text = read_text(path)?;
    let set = ParamSet::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| format!("{}: {e}", path.display()))?;
    // from_toml checked every key against the table.
    Ok(table
        .keys()
        .filter_map(|k| Some((k.clone(), set.try_get(k).ok()?)))
        .collect())
}

/// (name, vehicle value, file value) where they differ; `None` for a name the vehicle lacks.
fn param_diff(vehicle: &[ParamValue], file: &[(String, f64)]) -> Vec<Difference> {
    file.iter()
        .filter_map(
            |(name, want)| match vehicle.iter().find(|p| &p.name == name) {
                Some(p) if same_value(p.param_type, p.value, *want) => None,
                Some(p) => Some((name.clone(), Some(p.value), *want)),
                None => Some((name.clone(), None, *want)),
            },
        )
        .collect()
}

async fn list(s: &mut Session, out: &Out, target: Target) -> Result<u8, u8> {
    let all = download_params(s, out, target).await?;
    let human = all.iter().map(param_line).collect::<Vec<_>>().join("\n");
    Ok(out.ok(
        human,
        Json::obj([
            ("ok", Json::from(true)),
            ("params", Json::Arr(all.iter().map(param_json).collect())),
        ]),
    ))
}

async fn get(s: &mut Session, out: &Out, target: Target, name: &str) -> Result<u8, u8> {
    match s.run(&mut ParamGet::new(target, name)).await {
        Ok(p) => Ok(out.ok(
            param_line(&p).trim_start_matches(['*', ' ']),
            param_json(&p),
        )),
        Err(e) => Err(out.service_error(&format!("param get {name}"), &e)),
    }
}

async fn set(s: &mut Session, out: &Out, target: Target, name: &str, value: f64) -> Result<u8, u8> {
    let mut set = ParamSetService::new(target, name, value, type_of(name));
    let r = s
        .run(&mut set)
        .await
        .map_err(|e| out.service_error(&format!("param set {name}"), &e))?;
    let json = Json::obj([
        ("ok", Json::from(r.accepted)),
        ("name", Json::from(r.name.as_str())),
        ("requested", Json::from(r.requested)),
        ("value", Json::from(r.value)),
        ("reason", Json::from(r.reason.clone())),
    ]);
    Ok(if r.accepted {
        out.ok(r.summary(), json)
    } else {
        out.fail(exit::REFUSED, r.summary(), json)
    })
}

async fn save(s: &mut Session, out: &Out, target: Target, file: &Path) -> Result<u8, u8> {
    let all = download_params(s, out, target).await?;
    let mut set = ParamSet::default();
    for p in &all {
        if let Err(e) = set.set_by_name(&p.name, p.value) {
            eprintln!("gcs: not saved: {e}");
        }
    }
    write_text(file, &set.to_toml()).map_err(|e| out.fail(exit::REFUSED, e, Json::Obj(vec![])))?;
    Ok(out.ok(
        format!("saved {} parameters to {}", all.len(), file.display()),
        Json::obj([
            ("ok", Json::from(true)),
            ("count", Json::from(all.len() as f64)),
            ("file", Json::from(file.display().to_string())),
        ]),
    ))
}

/// The file's parameters and where the vehicle differs from them.
async fn compare(
    s: &mut Session,
    out: &Out,
    target: Target,
    file: &Path,
) -> Result<(Vec<(String, f64)>, Vec<Difference>), u8> {
    let wanted = param_file(file).map_err(|e| out.fail(exit::REFUSED, e, Json::Obj(vec![])))?;
    let all = download_params(s, out, target).await?;
    let diff = param_diff(&all, &wanted);
    Ok((wanted, diff))
}

/// Exit 1 when the vehicle differs, as diff(1) does.
async fn diff(s: &mut Session, out: &Out, target: Target, file: &Path) -> Result<u8, u8> {
    let (wanted, diff) = compare(s, out, target, file).await?;
    let human = if diff.is_empty() {
        format!(
            "the vehicle matches {} ({} parameters)",
            file.display(),
            wanted.len()
        )
    } else {
        diff.iter()
            .map(|(n, v, f)| {
                format!(
                    "{n}: vehicle {} file {}",
                    v.map_or("(missing)".into(), fmt_value),
                    fmt_value(*f)
                )
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let rows = diff
        .iter()
        .map(|(n, v, f)| {
            Json::obj([
                ("name", Json::from(n.as_str())),
                ("vehicle", Json::from(*v)),
                ("file", Json::from(*f)),
            ])
        })
        .collect();
    let json = Json::obj([
        ("ok", Json::from(true)),
        ("same", Json::from(diff.is_empty())),
        ("diff", Json::Arr(rows)),
    ]);
    out.ok(human, json);
    Ok(if diff.is_empty() {
        exit::OK
    } else {
        exit::REFUSED
    })
}

/// Sets each parameter that differs; the refusals are said together at the end.
async fn load(s: &mut Session, out: &Out, target: Target, file: &Path) -> Result<u8, u8> {
    let (wanted, diff) = compare(s, out, target, file).await?;
    let mut refused = Vec::new();
    let mut changed = 0;
    for (name, _, value) in &diff {
        let mut set = ParamSetService::new(target, name, *value, type_of(name));
        match s.run(&mut set).await {
            Ok(r) if r.accepted => {
                changed += 1;
                if !out.json {
                    println!("{}", r.summary());
                }
            }
            Ok(r) => refused.push(r.summary()),
            Err(e) => refused.push(format!("{name}: {e}")),
        }
    }
    let json = Json::obj([
        ("ok", Json::from(refused.is_empty())),
        ("changed", Json::from(changed as f64)),
        (
            "refused",
            Json::Arr(refused.iter().map(|r| Json::from(r.as_str())).collect()),
        ),
    ]);
    let human = format!(
        "loaded {}: {changed} changed, {} already equal, {} refused",
        file.display(),
        wanted.len() - diff.len(),
        refused.len()
    );
    Ok(if refused.is_empty() {
        out.ok(human, json)
    } else {
        out.fail(
            exit::REFUSED,
            format!("{human}\n{}", refused.join("\n")),
            json,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn param_diff_lists_only_differences() {
        let v = |name: &str, value: f64| ParamValue {
            name: name.into(),
            index: 0,
            count: 2,
            value,
            param_type: type_of(name),
        };
        let vehicle = [v("ATT_LQR_R", 0.1f32 as f64), v("COM_RC_REQ", 1.0)];
        let file = [
            ("ATT_LQR_R".to_string(), 0.1),
            ("COM_RC_REQ".to_string(), 0.0),
            ("MIS_TAKEOFF_ALT".to_string(), 1.0),
        ];
        let d = param_diff(&vehicle, &file);
        assert_eq!(
            d,
            vec![
                ("COM_RC_REQ".into(), Some(1.0), 0.0),
                ("MIS_TAKEOFF_ALT".into(), None, 1.0)
            ]
        );
    }
}
