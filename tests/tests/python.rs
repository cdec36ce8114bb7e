//! The Python client (`client/python`) against the `tandem serve` of this build: runs its
//! `unittest` suite with `TANDEM_BIN` set to the binary under test. The suite starts its own
//! daemons, each with a unique service name, so it runs beside the other test binaries.
//!
//! Without python3 or its `iceoryx2` package the test is skipped with a message — unless
//! `TANDEM_REQUIRE_PYTHON=1` (set by `.ci/run`) makes that a failure. The suite imports
//! `tandem_client` from this checkout (`client/python` goes first on `PYTHONPATH`), so it
//! tests these sources even where an older copy is installed, and a package that fails to
//! import (its layout checks run at import) fails the test instead of skipping it.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::Command;

fn python_path(package: &Path) -> std::ffi::OsString {
    let mut paths = vec![package.to_path_buf()];
    if let Some(existing) = std::env::var_os("PYTHONPATH") {
        paths.extend(std::env::split_paths(&existing));
    }
    std::env::join_paths(paths).unwrap()
}

#[test]
fn python_client_passes_its_tests_against_the_real_service() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let package = root.join("client/python");
    let pythonpath = python_path(&package);
    let required = std::env::var("TANDEM_REQUIRE_PYTHON").is_ok_and(|v| v == "1");

    let probe = Command::new("python3").args(["-c", "import iceoryx2"]).env("PYTHONPATH", &pythonpath).output();
    let missing = match &probe {
        Err(e) => Some(format!("python3 cannot be run: {e}")),
        Ok(out) if !out.status.success() => Some(String::from_utf8_lossy(&out.stderr).trim().to_owned()),
        Ok(_) => None,
    };
    if let Some(why) = missing {
        assert!(!required, "TANDEM_REQUIRE_PYTHON=1 but the Python client cannot run: {why}");
        eprintln!(
            "skipping the Python client tests ({why}); `python3 -m pip install iceoryx2==0.10.0 ./client/python` enables them"
        );
        return;
    }

    let out = Command::new("python3")
        .args(["-m", "unittest", "discover", "-s", "client/python/tests", "-v"])
        .current_dir(&root)
        .env("PYTHONPATH", &pythonpath)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .env("TANDEM_BIN", tandem_tests::tandem_binary())
        .output()
        .expect("python3 runs");
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    eprintln!("{log}");
    assert!(out.status.success(), "the Python client's tests failed:\n{log}");
}
