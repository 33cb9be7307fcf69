//! Test support shared by the cfpose crates' integration tests (a dev-dependency only).
//!
//! Some tests need what the repository does not hold: the real sample data in
//! `../shared/data` beside the workspace, or the project's Python with torch (the reference
//! implementation). On a developer's machine such a test skips with a line saying why; under
//! CI (`CI=true`, as `.ci/run` runs) a missing input fails the test instead, so a CI run
//! cannot pass by skipping.

use std::path::{Path, PathBuf};

/// The environment variable that marks a CI run.
pub const CI_VAR: &str = "CI";

/// Where the shared sample data lies, relative to the workspace root.
pub const SHARED_DATA: &str = "../shared/data";

/// The workspace root (this crate sits in `crates/cfpose-testkit`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Whether this is a CI run: `CI` is `true` or `1` (any case).
pub fn under_ci() -> bool {
    is_ci(std::env::var(CI_VAR).ok().as_deref())
}

fn is_ci(value: Option<&str>) -> bool {
    value.is_some_and(|v| v.eq_ignore_ascii_case("true") || v == "1")
}

/// `found` when it is there. When it is `None`: under CI a panic saying `what` is required
/// there; elsewhere a line `skipping: WHAT not found (HINT)` and `None`, for the caller to
/// return early.
pub fn require_or_skip<T>(found: Option<T>, what: &str, hint: &str) -> Option<T> {
    require_or_skip_in(under_ci(), found, what, hint)
}

/// [`require_or_skip`] with the CI decision passed in.
pub fn require_or_skip_in<T>(ci: bool, found: Option<T>, what: &str, hint: &str) -> Option<T> {
    if found.is_some() {
        return found;
    }
    if ci {
        panic!("{what} not found ({hint}): it is required under CI ({CI_VAR}=true)");
    }
    println!("skipping: {what} not found ({hint})");
    None
}

/// The folder `../shared/data/SUB` beside the workspace, or `None` after printing why the
/// caller's test skips (a panic under CI: see [`require_or_skip`]).
pub fn shared_data(sub: &str) -> Option<PathBuf> {
    shared_data_in(under_ci(), &workspace_root(), sub)
}

fn shared_data_in(ci: bool, root: &Path, sub: &str) -> Option<PathBuf> {
    let p = root.join(SHARED_DATA).join(sub);
    require_or_skip_in(
        ci,
        p.is_dir().then(|| p.clone()),
        &format!("{SHARED_DATA}/{sub}"),
        &format!("the sample data, looked for at {}", p.display()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ci_is_true_or_one() {
        for (v, ci) in [
            (None, false),
            (Some(""), false),
            (Some("false"), false),
            (Some("0"), false),
            (Some("true"), true),
            (Some("TRUE"), true),
            (Some("1"), true),
        ] {
            assert_eq!(is_ci(v), ci, "{v:?}");
        }
    }

    #[test]
    fn what_is_found_is_returned_under_ci_or_not() {
        for ci in [false, true] {
            assert_eq!(require_or_skip_in(ci, Some(3), "x", "y"), Some(3));
        }
    }

    #[test]
    fn a_missing_input_skips_on_a_user_machine() {
        assert_eq!(require_or_skip_in::<u8>(false, None, "x", "y"), None);
    }

    #[test]
    #[should_panic(expected = "python with torch not found (run setup): it is required under CI")]
    fn a_missing_input_fails_under_ci() {
        require_or_skip_in::<u8>(true, None, "python with torch", "run setup");
    }

    #[test]
    fn shared_data_is_beside_the_workspace() {
        let tmp = std::env::temp_dir().join(format!("cfpose-testkit-{}", std::process::id()));
        let root = tmp.join("repo");
        let sample = tmp.join("shared/data/sample");
        std::fs::create_dir_all(&root).unwrap();
        std::fs::create_dir_all(&sample).unwrap();
        for ci in [false, true] {
            let got = shared_data_in(ci, &root, "sample").unwrap();
            assert_eq!(got.canonicalize().unwrap(), sample.canonicalize().unwrap());
        }
        assert_eq!(shared_data_in(false, &root, "absent"), None);
        let under_ci = std::panic::catch_unwind(|| shared_data_in(true, &root, "absent"));
        std::fs::remove_dir_all(&tmp).unwrap();
        let msg = under_ci.unwrap_err();
        let msg = msg.downcast_ref::<String>().unwrap();
        assert!(
            msg.starts_with("../shared/data/absent not found (the sample data"),
            "{msg}"
        );
        assert!(msg.contains("required under CI"), "{msg}");
    }
}
