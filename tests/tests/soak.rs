//! A short crash soak: `tandem soak --crash` for 30 s — four clients at 50 Hz coming and
//! going, the service killed with SIGKILL and restarted at seeded random intervals. Every
//! request ends exactly one way (a usable plan accepted before its deadline, or its monitor's
//! stop fired exactly once), and resources are reported.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::process::{Command, Stdio};

#[test]
fn a_short_crash_soak_ends_every_request_exactly_one_way() {
    let name = tandem_tests::unique_service("crash-soak");
    let out = Command::new(tandem_tests::tandem_binary())
        .args(["soak", "--crash", "--minutes", "0.5", "--service", &name, "--seed", "3"])
        .args(["--kill-min-s", "4", "--kill-max-s", "9", "--client-min-s", "1", "--client-max-s", "6"])
        .stderr(Stdio::null())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let s: serde_json::Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
    let brief = {
        let mut s = s.clone();
        s.as_object_mut().unwrap().remove("samples");
        s
    };
    assert!(out.status.success(), "{brief:#}");
    assert_eq!(s["clean"], true, "{brief:#}");
    assert!(s["restarts"].as_u64().unwrap() >= 1, "{brief:#}");
    assert!(s["client_sessions"].as_u64().unwrap() > 4, "{brief:#}");
    let requests = s["requests"].as_u64().unwrap();
    let valid = s["answered_valid_before_deadline"].as_u64().unwrap();
    let fired = s["monitor_fired_once"].as_u64().unwrap();
    assert!(requests > 0 && valid > 0, "{brief:#}");
    assert_eq!(valid + fired, requests, "{brief:#}");
    for zero in ["lost", "monitor_fired_more_than_once", "accepted_and_fired", "invalid_plans"] {
        assert_eq!(s[zero], 0, "{zero}: {brief:#}");
    }
    assert!(s["service_rss_kb"]["max"].as_u64().is_some(), "{brief:#}");
    assert!(s["shm_bytes"]["end"].as_u64().is_some(), "{brief:#}");
}
