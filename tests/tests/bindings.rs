//! The generated bindings of the message layouts (issue 20): the C header compiles with the
//! system `cc` and its `_Static_assert`s on every offset and size hold; the Python module
//! imports with the system `python3` and its own checks of every offset and size hold.

use std::process::Command;
use stem_tests::{scratch_dir, workspace_path};

#[test]
fn the_c_header_compiles_and_its_static_asserts_hold() {
    let dir = scratch_dir("bindings-c");
    let src = dir.join("check.c");
    std::fs::write(
        &src,
        "#include \"stem_msgs.h\"\nint main(void) { stem_StateMsg m = {0}; return (int)m.nd; }\n",
    )
    .expect("write");
    let out = Command::new("cc")
        .args(["-std=c11", "-Wall", "-Werror", "-I"])
        .arg(workspace_path("bindings"))
        .arg(&src)
        .arg("-o")
        .arg(dir.join("check"))
        .output()
        .expect("the system cc runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(dir.join("check")).status().expect("runs");
    assert_eq!(run.code(), Some(0));
}

#[test]
fn the_python_module_imports_and_checks_every_offset() {
    let code = "import sys; sys.path.insert(0, sys.argv[1]); import stem_msgs as m; \
                print(m.MAX_DRONES, __import__('ctypes').sizeof(m.StateMsg))";
    let out = Command::new("python3")
        .args(["-c", code])
        .arg(workspace_path("bindings"))
        .output()
        .expect("the system python3 runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let state = stem_msgs::layouts()
        .into_iter()
        .find(|l| l.name == "stem::StateMsg")
        .expect("StateMsg");
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        format!("16 {}", state.size)
    );
}
