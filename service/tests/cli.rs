//! The `tandem` binary as a user runs it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::path::Path;
use std::process::{Command, Output};

fn tandem(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tandem")).args(args).output().expect("tandem runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "stderr: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

#[test]
fn plan_on_built_in_defaults_prints_a_plan() {
    let plan = json(&tandem(&["plan"]));
    assert_eq!(plan["status"], "ok");
    assert_eq!(plan["map"], "generated:seed=1");
    assert_eq!(plan["waypoints"][0][0], 0.0);
    assert_eq!(plan["waypoints"][0][1], plan["theta0"]);
    assert_eq!(plan["theta_at_vertices"].as_array().unwrap().len(), plan["human_path"].as_array().unwrap().len());
    // Same seed, same plan.
    assert_eq!(plan["waypoints"], json(&tandem(&["plan"]))["waypoints"]);
}

#[test]
fn bad_input_on_the_command_line_is_a_bad_request_plan() {
    let plan = json(&tandem(&["plan", "--start", "NaN,5,0", "--path", "3,5"]));
    assert_eq!(plan["status"], "bad_request");
    assert!(plan["reason"].as_str().unwrap().contains("finite"));
}

#[test]
fn a_missing_map_is_an_error_naming_the_file() {
    let out = tandem(&["plan", "--map", "/nonexistent/office.yaml"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/office.yaml"));
}

#[test]
fn generate_sample_plan_and_render_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    assert!(tandem(&["map", "generate", "--seed", "3", "--out", &p("office.yaml")]).status.success());
    assert!(Path::new(&p("office.pgm")).exists());
    assert!(tandem(&["cases", "--map", &p("office.yaml"), "--n", "6", "--seed", "2", "--out", &p("cases.json")]).status.success());

    // Append a malformed case: it must come back as one bad_request plan, in order.
    let mut cases: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p("cases.json")).unwrap()).unwrap();
    cases["cases"].as_array_mut().unwrap().push(serde_json::json!({"theta0": "north", "human_path": []}));
    std::fs::write(p("cases.json"), cases.to_string()).unwrap();

    let out = tandem(&["plan", "--map", &p("office.yaml"), "--cases", &p("cases.json"), "--out", &p("plans.json")]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let plans: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p("plans.json")).unwrap()).unwrap();
    let plans = plans["cases"].as_array().unwrap();
    assert_eq!(plans.len(), 7);
    for (i, plan) in plans.iter().enumerate() {
        assert_eq!(plan["case"], i);
    }
    assert_eq!(plans[6]["status"], "bad_request");

    for out_name in ["plans.png", "plans.svg"] {
        let out = tandem(&["render", &p("plans.json"), "--out", &p(out_name)]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let png = image::open(p("plans.png")).unwrap();
    assert!(png.width() > 500 && png.height() > 500);
    assert!(std::fs::read_to_string(p("plans.svg")).unwrap().contains("<polyline"));
}
