//! `--instance N`: PX4's multi-vehicle SITL numbering, so several SITLs share one machine
//! and one ground station hears them all. Pure: the ports and ids from N.

use std::path::PathBuf;

/// The ground stations' UDP port every instance pushes to (QGC, MAVProxy, gcs).
pub const GCS_PORT: u16 = 14550;
/// Highest instance: its system id, N + 1, stays below the ground station's 255.
pub const MAX_INSTANCE: u16 = 253;

/// One instance's ids, ports and files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Layout {
    pub instance: u16,
    /// MAVLink system id: N + 1.
    pub system_id: u8,
    /// The vehicle's ground-station port (18570 + N) and where it pushes (`--gcs-port`).
    pub gcs_local: u16,
    pub gcs_remote: u16,
    /// The vehicle's API port (14580 + N) and where it pushes (14540 + N, MAVSDK's).
    pub api_local: u16,
    pub api_remote: u16,
    /// sim-bridge's lockstep TCP port: 4560 + N.
    pub lockstep_tcp: u16,
}

impl Layout {
    /// Instance `n` pushing its ground link to `gcs_port`; refuses a layout whose ports clash.
    pub fn new(n: u16, gcs_port: u16) -> Result<Layout, String> {
        if n > MAX_INSTANCE {
            return Err(format!(
                "--instance {n}: at most {MAX_INSTANCE} (the system id is N + 1, below the ground station's 255)"
            ));
        }
        let l = Layout {
            instance: n,
            system_id: (n + 1) as u8,
            gcs_local: 18570 + n,
            gcs_remote: gcs_port,
            api_local: 14580 + n,
            api_remote: 14540 + n,
            lockstep_tcp: 4560 + n,
        };
        if l.api_remote == l.gcs_remote || l.api_local == l.gcs_remote {
            return Err(format!(
                "--instance {n}: its API port {} would be the ground stations' port {gcs_port}; pick another instance or --gcs-port",
                l.api_remote
            ));
        }
        Ok(l)
    }

    /// The autopilot's link and id options for this layout.
    pub fn autopilot_args(&self) -> Vec<(&'static str, String)> {
        vec![
            ("--sysid", self.system_id.to_string()),
            ("--gcs", format!("udpout:127.0.0.1:{}", self.gcs_remote)),
            ("--gcs-bind", format!("udpin:0.0.0.0:{}", self.gcs_local)),
            ("--api", format!("udpout:127.0.0.1:{}", self.api_remote)),
            ("--api-bind", format!("udpin:0.0.0.0:{}", self.api_local)),
        ]
    }

    /// A file or folder of this instance: `name` for instance 0 (the single-SITL layout),
    /// `instance_N/name` for the others, as PX4's SITL keeps one working folder each.
    pub fn own_path(&self, name: &str) -> PathBuf {
        match self.instance {
            0 => PathBuf::from(name),
            n => PathBuf::from(format!("instance_{n}")).join(name),
        }
    }
}

/// Whether the user's `--autopilot-arg`s already set `flag` (as `--flag=V` or `--flag V`).
fn user_sets(user_args: &[String], flag: &str) -> bool {
    user_args.iter().any(|a| {
        a == flag
            || a.strip_prefix(flag)
                .is_some_and(|rest| rest.starts_with('='))
    })
}

impl Layout {
    /// The layout's autopilot options as `--flag=V`, less those the user's
    /// `--autopilot-arg`s set: theirs win, and a link they name keeps no bind of ours (a
    /// bind is only for a udpout: link).
    pub fn autopilot_args_beside(&self, user_args: &[String]) -> Vec<String> {
        self.autopilot_args()
            .into_iter()
            .filter(|(flag, _)| {
                let link = flag.strip_suffix("-bind").unwrap_or(flag);
                !user_sets(user_args, flag) && !user_sets(user_args, link)
            })
            .map(|(flag, v)| format!("{flag}={v}"))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// System id, then the ground, API and lockstep ports.
    fn numbers(l: &Layout) -> (u8, u16, u16, u16, u16, u16) {
        (
            l.system_id,
            l.gcs_local,
            l.gcs_remote,
            l.api_local,
            l.api_remote,
            l.lockstep_tcp,
        )
    }

    #[test]
    fn instance_zero_is_px4s_single_vehicle_layout() {
        let l = Layout::new(0, GCS_PORT).unwrap();
        assert_eq!(numbers(&l), (1, 18570, 14550, 14580, 14540, 4560));
        assert_eq!(l.own_path("logs"), PathBuf::from("logs"));
    }

    #[test]
    fn instance_n_shifts_every_port_but_the_ground_stations() {
        let l = Layout::new(3, GCS_PORT).unwrap();
        assert_eq!(numbers(&l), (4, 18573, 14550, 14583, 14543, 4563));
        assert_eq!(
            l.own_path("sitl-params.toml"),
            PathBuf::from("instance_3/sitl-params.toml")
        );
        let args = l.autopilot_args();
        assert!(args.contains(&("--sysid", "4".into())));
        assert!(args.contains(&("--gcs-bind", "udpin:0.0.0.0:18573".into())));
        assert!(args.contains(&("--api", "udpout:127.0.0.1:14543".into())));
    }

    #[test]
    fn refuses_clashes_and_ids_past_254() {
        assert_eq!(Layout::new(MAX_INSTANCE, GCS_PORT).unwrap().system_id, 254);
        assert!(Layout::new(MAX_INSTANCE + 1, GCS_PORT)
            .unwrap_err()
            .contains("at most 253"));
        // 14540 + 10 is 14550: PX4's layout clashes there too.
        assert!(Layout::new(10, GCS_PORT).unwrap_err().contains("14550"));
        assert!(Layout::new(10, 14650).is_ok());
    }

    #[test]
    fn the_users_autopilot_args_win() {
        let l = Layout::new(1, GCS_PORT).unwrap();
        let user = vec![
            "--gcs=tcpout:10.0.0.2:5760".to_string(),
            "--sysid".into(),
            "7".into(),
        ];
        assert_eq!(
            l.autopilot_args_beside(&user),
            [
                "--api=udpout:127.0.0.1:14541",
                "--api-bind=udpin:0.0.0.0:14581"
            ]
        );
        let bind_only = vec!["--api-bind=udpin:0.0.0.0:15000".to_string()];
        let args = l.autopilot_args_beside(&bind_only);
        assert!(args.contains(&"--api=udpout:127.0.0.1:14541".to_string()));
        assert!(!args.iter().any(|a| a.starts_with("--api-bind")));
        assert!(!user_sets(&["--gcs-bind=x".to_string()], "--gcs"));
    }
}
