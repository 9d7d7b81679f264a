//! Tests of the sweep spec: grid order, LHS strata, whole-number draws, the digest, and bad
//! specs naming their key. A child of `spec`.

use super::*;

const SPEC: &str = r#"
rig = "mapaman"
trajectory = "step"
strategies = ["dual", "double-dual"]
[axes]
"dual.kpo" = [0.3, 0.5, 0.8]
backlash_deg = { from = 0.5, to = 2.0, steps = 4 }
"#;

#[test]
fn a_grid_is_every_combination_last_axis_fastest() {
    let s = SweepSpec::parse(SPEC).unwrap();
    // Keys in order: backlash_deg, dual.kpo.
    assert_eq!(s.axes[0].key, "backlash_deg");
    let p = s.points();
    assert_eq!(p.len(), 12);
    assert_eq!(p[0], vec![AxisValue::Num(0.5), AxisValue::Num(0.3)]);
    assert_eq!(p[1], vec![AxisValue::Num(0.5), AxisValue::Num(0.5)]);
    assert_eq!(p[11], vec![AxisValue::Num(2.0), AxisValue::Num(0.8)]);
}

#[test]
fn lhs_uses_each_stratum_once_and_is_seeded() {
    let text = format!("{SPEC}[sampling]\nmethod = \"lhs\"\nn = 10\nseed = 7\n");
    let s = SweepSpec::parse(&text).unwrap();
    let p = s.points();
    assert_eq!(p.len(), 10);
    let mut strata: Vec<usize> = p
        .iter()
        .map(|pt| match pt[0] {
            AxisValue::Num(x) => (((x - 0.5) / 1.5) * 10.0) as usize,
            _ => unreachable!(),
        })
        .collect();
    strata.sort_unstable();
    assert_eq!(strata, (0..10).collect::<Vec<_>>());
    assert_eq!(p, SweepSpec::parse(&text).unwrap().points());
    let other = text.replace("seed = 7", "seed = 8");
    assert_ne!(p, SweepSpec::parse(&other).unwrap().points());
}

#[test]
fn integer_axes_draw_whole_numbers() {
    let text = "trajectory = \"step\"\nstrategies = [\"single\"]\n[axes]\nmech_seed = { from = 1, to = 3 }\n[sampling]\nmethod = \"random\"\nn = 30\n";
    let s = SweepSpec::parse(text).unwrap();
    for p in s.points() {
        let AxisValue::Num(x) = p[0] else { panic!() };
        assert!(x.fract() == 0.0 && (1.0..=3.0).contains(&x), "{x}");
    }
    assert_eq!(
        SweepSpec::parse(&text.replace("random", "grid").replace("n = 30\n", ""))
            .unwrap()
            .points_total(),
        3
    );
}

#[test]
fn the_hash_follows_the_spec_not_its_layout() {
    let a = SweepSpec::parse(SPEC).unwrap();
    let b = SweepSpec::parse(&SPEC.replace(" = ", "=")).unwrap();
    assert_eq!(a.hash, b.hash);
    let c = SweepSpec::parse(&SPEC.replace("0.8]", "0.9]")).unwrap();
    assert_ne!(a.hash, c.hash);
}

#[test]
fn bad_specs_name_the_key() {
    for (text, key) in [
        ("rig = \"scara\"", "`rig`"),
        ("repeats = 0", "`repeats`"),
        ("colour = 1", "`colour`"),
        ("[axes]\n\"dual.kpo\" = [0.3, 9]", "`axes.dual.kpo`"),
        ("[axes]\n\"dual.kpx\" = [0.3]", "`axes.dual.kpx`"),
        (
            "strategies = [\"dual\"]\n[axes]\n\"double-dual.kp2\" = [0.3]",
            "`axes.double-dual.kp2`",
        ),
        ("[axes]\ntablet_scale = [1.0]", "`axes.tablet_scale`"),
        (
            "[axes]\nbacklash_deg = { from = 2, to = 1, steps = 2 }",
            "`axes.backlash_deg.to`",
        ),
        (
            "[axes]\nbacklash_deg = { from = 1, to = 2 }",
            "`axes.backlash_deg.steps`",
        ),
        ("[axes]\nbacklash_deg = \"big\"", "`axes.backlash_deg`"),
        (
            "[axes]\ntrajectory = [\"circle:radius_mm=80\"]",
            "`axes.trajectory`",
        ),
        ("[sampling]\nmethod = \"sobol\"", "`sampling.method`"),
        ("[sampling]\nmethod = \"lhs\"", "`sampling.n`"),
        ("[axes]\nbacklash_deg = [1, 1]", "`axes.backlash_deg[1]`"),
    ] {
        let e = SweepSpec::parse(&format!("trajectory = \"step\"\n{text}")).unwrap_err();
        let named = match &e {
            SpecError::Key { key, .. } => format!("`{key}`"),
            SpecError::Toml(_) => String::new(),
        };
        assert_eq!(named, key, "{text}: {e}");
    }
}

/// The run reuses the experiments planned while the spec was checked (the same plan, not a
/// second one), and only while the spec's fields still say what they were built from.
#[test]
fn the_checked_plans_serve_the_run_while_the_spec_is_unchanged() {
    let mut s = SweepSpec::parse(SPEC).unwrap();
    let a = s.base("step", s.seed).unwrap();
    let b = s.base("step", s.seed).unwrap();
    assert!(std::sync::Arc::ptr_eq(&a.plan, &b.plan));
    // Another seed, another field: built afresh, with it.
    let c = s.base("step", s.seed + 1).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&a.plan, &c.plan));
    assert_eq!(c.seed, s.seed + 1);
    s.repeats += 2;
    let d = s.base("step", s.seed).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&a.plan, &d.plan));
    assert_eq!(d.repeats, a.repeats + 2);
    assert_eq!(format!("{:?}", s.planned), "[\"step\"]");
}
