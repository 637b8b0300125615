//! Writes the generated bindings, `bindings/stem_msgs.h` and `bindings/stem_msgs.py`, from the
//! layouts of `stem_msgs` (run from anywhere: `cargo run -p stem-msgs --example bindings`).

fn main() -> std::process::ExitCode {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../bindings");
    for (file, text) in [
        ("stem_msgs.h", stem_msgs::bindings::c_header()),
        ("stem_msgs.py", stem_msgs::bindings::python_module()),
    ] {
        let path = dir.join(file);
        if let Err(e) = std::fs::write(&path, text) {
            eprintln!("{}: {e}", path.display());
            return std::process::ExitCode::from(1);
        }
        println!("wrote {}", path.display());
    }
    std::process::ExitCode::SUCCESS
}
