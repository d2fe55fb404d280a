//! The README's firmware loop (`examples/firmware.rs`), run as a process: on its default spec
//! (two obstacles nobody trained on) the executed trajectory satisfies the spec and keeps its
//! invariants, and a spec it cannot fly is a clear error, not a panic.

mod common;

use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    // Anywhere: the model is in the binary.
    Command::new(common::example("firmware"))
        .args(args)
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap()
}

#[test]
fn the_default_spec_is_flown_satisfied_without_breaking_an_invariant() {
    let out = run(&[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("satisfied: true"), "{stdout}");
    assert!(stdout.contains("an invariant broken: false"), "{stdout}");
}

#[test]
fn a_spec_it_cannot_fly_is_an_error_with_exit_status_2() {
    for (spec, says) in [
        ("F[0,50] x >= 1", "50"),
        ("F[0,10] z >= 1", "z"),
        ("", "end of input"),
        ("G[0,30] !O1", "O1"),
    ] {
        let out = run(&[spec]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{spec}: {stderr}");
        assert!(stderr.starts_with("firmware: "), "{spec}: {stderr}");
        assert!(stderr.contains(says), "{spec}: {stderr}");
        assert!(!stderr.contains("panicked"), "{spec}: {stderr}");
    }
}
