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
fn the_sweep_plans_for_the_objective_asked_and_refuses_it_for_other_planners() {
    let safest = json(&tandem(&["plan", "--planner", "sweep"]));
    let least = json(&tandem(&["plan", "--planner", "sweep", "--objective", "rotation"]));
    assert_eq!((&safest["status"], &least["status"]), (&"ok".into(), &"ok".into()));
    let rotation = |plan: &serde_json::Value| plan["stats"]["total_rotation"].as_f64().unwrap();
    assert!(rotation(&least) <= rotation(&safest) + 1e-9, "{} > {}", rotation(&least), rotation(&safest));
    // The centred plan keeps the safest plan's plane, hence its certified clearance.
    let centred = json(&tandem(&["plan", "--planner", "sweep", "--objective", "centre"]));
    assert_eq!(centred["status"], "ok");
    assert_eq!(centred["stats"]["min_clearance"], safest["stats"]["min_clearance"]);
    let out = tandem(&["plan", "--planner", "rrt", "--objective", "rotation"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--planner sweep"));
    let out = tandem(&["plan", "--planner", "sweep", "--objective", "shortest"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("clearance, rotation or centre"));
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
    assert!(
        tandem(&["cases", "--map", &p("office.yaml"), "--n", "6", "--seed", "2", "--out", &p("cases.json")])
            .status
            .success()
    );

    // Append a malformed case: it must come back as one bad_request plan, in order.
    let mut cases: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p("cases.json")).unwrap()).unwrap();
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

    // A plans file names its map per case: planned again without `--map`, it plans on that
    // map, not on the built-in floor plan, and gives the same answers.
    run_ok(&["plan", "--cases", &p("plans.json"), "--out", &p("again.json")]);
    let again: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p("again.json")).unwrap()).unwrap();
    let again = again["cases"].as_array().unwrap();
    assert_eq!(again.len(), plans.len());
    for (first, second) in plans.iter().zip(again) {
        assert_eq!(second["map"], first["map"]);
        assert_eq!(second["status"], first["status"]);
    }
    // Cases that name different maps, in a file that names none: which one is the user's
    // choice, not a guess.
    let mut mixed = serde_json::json!({"cases": [plans[0].clone(), plans[1].clone()]});
    mixed["cases"][1]["map"] = serde_json::json!("generated:seed=9");
    std::fs::write(p("mixed.json"), mixed.to_string()).unwrap();
    let out = tandem(&["plan", "--cases", &p("mixed.json")]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("different maps"));
    run_ok(&["plan", "--cases", &p("mixed.json"), "--map", &p("office.yaml")]);

    for out_name in ["plans.png", "plans.svg"] {
        let out = tandem(&["render", &p("plans.json"), "--out", &p(out_name)]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    }
    let png = image::open(p("plans.png")).unwrap();
    assert!(png.width() > 500 && png.height() > 500);
    assert!(std::fs::read_to_string(p("plans.svg")).unwrap().contains("<polyline"));
}

fn run_ok(args: &[&str]) -> Output {
    let out = tandem(args);
    assert!(out.status.success(), "tandem {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn shard_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect();
    files.sort();
    files
}

/// dataset → train → plan with the model → eval, as a user chains them, on a tiny scale;
/// the dataset is deterministic and its shards together are the full run.
#[test]
fn dataset_train_plan_and_eval_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).display().to_string();
    let small = ["--generated", "3", "--windows", "2", "--starts", "4", "--paths", "2", "--windows-per-shard", "1"];
    let dataset = |out: &str, extra: &[&str]| {
        let mut args = vec!["dataset", "--out", out];
        args.extend(small);
        args.extend(extra);
        run_ok(&args)
    };
    dataset(&p("full"), &[]);
    dataset(&p("again"), &[]);
    dataset(&p("part0"), &["--shard", "0/2"]);
    dataset(&p("part1"), &["--shard", "1/2"]);
    let full = shard_files(&dir.path().join("full"));
    assert!(full.len() >= 4, "one shard file per window");
    assert_eq!(full, shard_files(&dir.path().join("again")), "same seed, same dataset");
    let mut parts = shard_files(&dir.path().join("part0"));
    parts.extend(shard_files(&dir.path().join("part1")));
    parts.sort();
    assert_eq!(full, parts, "the shards together are the full run");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("full/manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["label_planner"], "rrt-shortcut");
    assert_eq!(manifest["maps"].as_array().unwrap().len(), 3);
    // Labels from the sweep's safest plans: deterministic as well.
    dataset(&p("sweep"), &["--labels", "sweep"]);
    dataset(&p("sweep-again"), &["--labels", "sweep"]);
    assert_eq!(shard_files(&dir.path().join("sweep")), shard_files(&dir.path().join("sweep-again")));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sweep/manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["label_planner"], "sweep-safest");
    assert!(manifest["num_samples"].as_u64().unwrap() > 0);
    // Centred labels: the same deviations labelled, by other plans.
    dataset(&p("centre"), &["--labels", "centre"]);
    let centre: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("centre/manifest.json")).unwrap()).unwrap();
    assert_eq!(centre["label_planner"], "sweep-centre");
    assert_eq!(centre["num_samples"], manifest["num_samples"]);
    assert_ne!(shard_files(&dir.path().join("centre")), shard_files(&dir.path().join("sweep")));
    // Labelled every 0.4 m along the path: the same deviations, more vertices each; the
    // spacing travels with the data into the model, which the guided planner then asks
    // about the path at that step.
    dataset(&p("fine"), &["--labels", "centre", "--vertex-spacing", "0.4"]);
    let fine: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("fine/manifest.json")).unwrap()).unwrap();
    assert_eq!(fine["input_conventions"]["vertex_spacing_m"], 0.4);
    assert_eq!(fine["num_samples"], manifest["num_samples"]);
    let vertices = |m: &str| {
        let (_, samples) = tandem_models::read_datasets(&[dir.path().join(m)]).unwrap();
        samples.iter().map(|s| s.path.len()).sum::<usize>()
    };
    assert!(vertices("fine") > vertices("centre"), "{} vs {}", vertices("fine"), vertices("centre"));
    run_ok(&["train", "--data", &p("fine"), "--out", &p("fine-model"), "--epochs", "1"]);
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("fine-model/model.json")).unwrap()).unwrap();
    assert_eq!(card["input_conventions"]["vertex_spacing_m"], 0.4);
    let plan = json(&tandem(&["plan", "--planner", "guided", "--model", &p("fine-model"), "--seed", "4"]));
    assert_eq!((plan["planner"].as_str(), plan["status"].as_str()), (Some("guided"), Some("ok")), "{plan}");
    let out = tandem(&["dataset", "--out", &p("bad"), "--vertex-spacing", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--vertex-spacing"));

    // Training on the shards reads them as one; validation is the last building.
    let out =
        run_ok(&["train", "--data", &p("part0"), &p("part1"), "--out", &p("model"), "--epochs", "2", "--seed", "3"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("generated:seed=103"));
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("model/model.json")).unwrap()).unwrap();
    assert_eq!(card["training"]["validation_maps"][0], "generated:seed=103");
    assert!(card["training"]["command"].as_str().unwrap().contains("train"));
    assert!(card["val_error_deg"].as_f64().unwrap().is_finite());
    let csv = std::fs::read_to_string(dir.path().join("model/metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "a header and one line per epoch");
    assert_eq!(card["architecture"]["arch"], "cspace", "the map-prepared network by default");
    let curves = std::fs::read(dir.path().join("model/learning_curves.png")).unwrap();
    assert!(curves.starts_with(b"\x89PNG"), "learning curves drawn");
    // The paper's network trains from the same data (its images); a building can be left out.
    run_ok(&[
        "train",
        "--data",
        &p("full"),
        "--out",
        &p("paper"),
        "--arch",
        "paper",
        "--epochs",
        "1",
        "--exclude-maps",
        "generated:seed=101",
    ]);
    let paper: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("paper/model.json")).unwrap()).unwrap();
    assert_eq!(paper["architecture"]["arch"], "paper");
    assert_eq!(paper["training"]["excluded_maps"][0], "generated:seed=101");
    assert!(paper["training"]["train_maps"].as_array().unwrap().iter().all(|m| m != "generated:seed=101"));

    // The trained model guides the planner; the plan carries its inference time.
    let plan = json(&tandem(&["plan", "--planner", "guided", "--model", &p("model"), "--seed", "4"]));
    assert_eq!(plan["planner"], "guided");
    assert_eq!(plan["status"], "ok");
    assert!(plan["stats"]["inference_ms"].as_f64().unwrap() > 0.0);
    assert!(plan["stats"]["time_ms"].as_f64().unwrap() >= plan["stats"]["inference_ms"].as_f64().unwrap());

    // A corrupt weights file is a clear error, not a panic and not a silent fallback.
    std::fs::create_dir_all(dir.path().join("broken")).unwrap();
    std::fs::copy(dir.path().join("model/model.json"), dir.path().join("broken/model.json")).unwrap();
    let weights = std::fs::read(dir.path().join("model/model.safetensors")).unwrap();
    std::fs::write(dir.path().join("broken/model.safetensors"), &weights[..weights.len() / 2]).unwrap();
    let out = tandem(&["plan", "--planner", "guided", "--model", &p("broken")]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("model.safetensors") && err.contains("corrupt"), "{err}");

    // Evaluation on a building the model never saw: statistics, every plan, the figure.
    run_ok(&[
        "eval",
        "--model",
        &p("model"),
        "--test-maps",
        "generated:seed=9",
        "--n",
        "6",
        "--seeds",
        "2",
        "--out",
        &p("results.json"),
        "--plot",
        &p("fig2.svg"),
        "--paper-model",
        &p("paper"),
    ]);
    let results: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("results.json")).unwrap()).unwrap();
    let comparisons = results["comparisons"].as_array().unwrap();
    assert!(comparisons.iter().any(|c| c["length"].is_null()), "an all-lengths entry");
    let plans = results["plans"].as_array().unwrap();
    assert!(!plans.is_empty());
    for plan in plans {
        assert!(plan["case"].is_u64() && plan["seed"].is_u64());
        assert!(["rrt", "guided", "sweep"].iter().any(|p| plan["planner"] == *p), "{}", plan["planner"]);
    }
    // All three planners ran, and the figure shows the third curve.
    assert!(plans.iter().any(|p| p["planner"] == "sweep"));
    let fig = std::fs::read_to_string(dir.path().join("fig2.svg")).unwrap();
    assert!(fig.starts_with("<svg") && fig.contains("sweep"));
    assert!(fig.contains("the paper&#39;s network") || fig.contains("the paper's network"), "both networks drawn");
    assert!(comparisons.iter().all(|c| c["guided_paper"]["runs"].as_u64().unwrap() > 0));
    // Testing on a training building is refused.
    let out = tandem(&[
        "eval",
        "--model",
        &p("model"),
        "--test-maps",
        "generated:seed=101",
        "--n",
        "2",
        "--out",
        &p("r2.json"),
        "--plot",
        &p("f2.svg"),
    ]);
    assert!(!out.status.success());
}

#[test]
fn guided_planning_on_defaults_uses_the_shipped_model() {
    let plan = json(&tandem(&["plan", "--planner", "guided"]));
    assert_eq!(plan["planner"], "guided");
    assert_eq!(plan["status"], "ok");
    assert!(plan["stats"]["inference_ms"].as_f64().is_some());
}
