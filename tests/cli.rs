//! The command line's help: every subcommand's text names the built-in scenes, methods and
//! stress cases there are, and no issue numbers.

use std::process::Command;

use microwalk::lab::{bench::Method, scenes, stress};

fn help(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_microwalk"))
        .args(args)
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn help_lists_what_there_is() {
    let all = ["", "info", "compare", "bench", "render", "stress"].map(|c| {
        let args: Vec<&str> = [c].into_iter().filter(|c| !c.is_empty()).collect();
        (c, help(&args))
    });
    for (command, text) in &all {
        assert!(!text.to_lowercase().contains("issue"), "{command}: {text}");
    }
    let text = |name: &str| &all.iter().find(|(c, _)| *c == name).unwrap().1;
    for command in ["compare", "bench", "render"] {
        let scenes_line = format!("[possible values: {}]", scenes::NAMES.join(", "));
        assert!(text(command).contains(&scenes_line), "{command}");
    }
    let methods = Method::ALL.map(Method::name).join(", ");
    for command in ["bench", "render"] {
        let line = format!("[possible values: {methods}]");
        assert!(text(command).contains(&line), "{command}");
    }
    for (case, _) in stress::CASES {
        assert!(text("stress").contains(case), "{case}");
    }
}
