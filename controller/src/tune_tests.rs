//! Tests of `tune`: the levels and held-out draws, counts before variants, refusals up front,
//! and that infeasible candidates are never proposed. A child of `tune`.

use super::*;

fn robust(name: &str, lo: f64, hi: f64) -> Robust {
    Robust {
        def: crate::params::plant_param(name).unwrap(),
        lo,
        hi,
    }
}

#[test]
fn the_search_uses_the_levels_and_holds_out_interior_draws() {
    let (_, traj) = crate::experiment::build_spec(RigKind::Mapaman, "step").unwrap();
    let cfg = TuneConfig {
        kind: RigKind::Mapaman,
        strategy: Strategy::Dual,
        plan: crate::experiment::plan(RigKind::Mapaman, &traj).unwrap(),
        base: PlantParams::for_rig(RigKind::Mapaman),
        start: Gains::default_for(RigKind::Mapaman, Strategy::Dual),
        gains: default_gains(
            RigKind::Mapaman,
            Strategy::Dual,
            &Gains::default_for(RigKind::Mapaman, Strategy::Dual),
        ),
        robust: vec![
            robust("backlash_deg", 0.5, 2.0),
            robust("mech_seed", 1.0, 3.0),
        ],
        aggregate: Aggregate::Worst,
        iterations: 1,
        repeats: 1,
        seed: 1,
        rate_hz: 1000.0,
        held_out: 4,
        workers: 1,
    };
    let t = cfg.training();
    assert_eq!(t.len(), 6);
    assert_eq!(cfg.training_len(), 6);
    assert_eq!(t[0].values, vec![0.5, 1.0]);
    assert_eq!(t[5].values, vec![2.0, 3.0]);
    let h = cfg.held_out();
    assert_eq!(h.len(), 4);
    for v in &h {
        assert!(v.values[0] > 0.5 && v.values[0] < 2.0, "{v:?}");
        assert!([1.0, 2.0, 3.0].contains(&v.values[1]));
        assert_ne!(v.seed, cfg.seed);
    }
    assert_eq!(h, cfg.held_out());
    let names: Vec<&str> = cfg.gains.iter().map(|d| d.name).collect();
    assert_eq!(names, ["kpo", "kdo"]);
    let rrr3 = Gains::default_for(RigKind::Rrr3, Strategy::Single);
    assert_eq!(
        default_gains(RigKind::Rrr3, Strategy::Single, &rrr3)
            .iter()
            .map(|d| d.name)
            .collect::<Vec<_>>(),
        ["kp", "kd"]
    );
    // A gain that starts at 0 is not varied by default.
    let mut g = cfg.start;
    g.set(RigKind::Mapaman, Strategy::Dual, "kpo", 0.0).unwrap();
    let names: Vec<&str> = default_gains(RigKind::Mapaman, Strategy::Dual, &g)
        .iter()
        .map(|d| d.name)
        .collect();
    assert_eq!(names, ["kdo"]);
    // Without its own loop's gains, the inner PD's, as for the single loop; without those
    // either, a sentence.
    g.set(RigKind::Mapaman, Strategy::Dual, "kdo", 0.0).unwrap();
    let names: Vec<&str> = default_gains(RigKind::Mapaman, Strategy::Dual, &g)
        .iter()
        .map(|d| d.name)
        .collect();
    assert_eq!(names, ["kp", "kd"]);
    g.set(RigKind::Mapaman, Strategy::Dual, "kp", 0.0).unwrap();
    g.set(RigKind::Mapaman, Strategy::Dual, "kd", 0.0).unwrap();
    let e = resolve_gains(RigKind::Mapaman, Strategy::Dual, &g, &[]).err();
    assert!(matches!(e, Some(TuneError::AllZero("dual"))), "{e:?}");
}

#[test]
fn variant_counts_are_known_before_the_variants_and_bad_variants_are_refused_up_front() {
    let (_, traj) = crate::experiment::build_spec(RigKind::Mapaman, "step").unwrap();
    let mut cfg = TuneConfig {
        kind: RigKind::Mapaman,
        strategy: Strategy::Dual,
        plan: crate::experiment::plan(RigKind::Mapaman, &traj).unwrap(),
        base: PlantParams::for_rig(RigKind::Mapaman),
        start: Gains::default_for(RigKind::Mapaman, Strategy::Dual),
        gains: Vec::new(),
        robust: Vec::new(),
        aggregate: Aggregate::Worst,
        iterations: 1,
        repeats: 1,
        seed: 1,
        rate_hz: 1000.0,
        held_out: 3,
        workers: 1,
    };
    for (set, n) in [
        ("backlash_deg=1", 1),
        ("backlash_deg=0.5..2", 2),
        ("mech_seed=1..4", 4),
        ("mech_seed=1..5", 5),
        ("mech_seed=1..9,backlash_deg=0.5..2", 6),
    ] {
        cfg.robust = parse_robust(RigKind::Mapaman, set).unwrap();
        assert_eq!(cfg.training_len(), n, "{set}");
        assert_eq!(cfg.training().len() as u64, n, "{set}");
        cfg.check_variants().unwrap();
    }
    // Every float parameter at once: counted in no time, far too many to make.
    let all: Vec<String> = crate::params::PLANT_PARAMS
        .iter()
        .filter(|d| !INTEGER_PARAMS.contains(&d.name))
        .filter(|d| d.min < d.max && d.only.is_none_or(|k| k == RigKind::Mapaman))
        .map(|d| format!("{}={}..{}", d.name, d.min, d.max))
        .collect();
    cfg.robust = parse_robust(RigKind::Mapaman, &all.join(",")).unwrap();
    assert!(cfg.training_len() >= 1 << 15, "{}", cfg.training_len());
    // A physics rate the control rate does not divide, at a level or in a held-out draw.
    for set in ["physics_hz=1500", "physics_hz=1000..3000"] {
        cfg.robust = parse_robust(RigKind::Mapaman, set).unwrap();
        let e = cfg.check_variants().unwrap_err();
        assert!(matches!(e, TuneError::CannotRun { .. }), "{set}: {e}");
        assert!(e.to_string().contains("variant {physics_hz="), "{set}: {e}");
    }
    for set in ["mech_seed=1.5..2.5", "physics_hz=2000.5"] {
        let e = parse_robust(RigKind::Mapaman, set).err().unwrap();
        assert!(matches!(e, TuneError::NotWhole { .. }), "{set}: {e}");
    }
}

/// Started below the stiffness the step needs (the live loop would trip on the following
/// error), the search climbs out of the infeasible region and proposes gains that pass
/// every variant, search and held out alike.
#[test]
fn infeasible_candidates_are_never_proposed() {
    let kind = RigKind::Mapaman;
    let (_, traj) = crate::experiment::build_spec(kind, "step").unwrap();
    let mut start = Gains::default_for(kind, Strategy::Single);
    start.kp = 20.0;
    let kp = gain_defs(kind, Strategy::Single)
        .iter()
        .find(|d| d.name == "kp")
        .unwrap();
    let cfg = TuneConfig {
        kind,
        strategy: Strategy::Single,
        plan: crate::experiment::plan(kind, &traj).unwrap(),
        // The first release's plant: on it a stiffer inner loop alone clears the
        // following-error limit (on `paper` the link friction needs more than K_p).
        base: PlantParams::ideal(kind),
        start,
        gains: vec![kp],
        robust: vec![robust("backlash_deg", 1.0, 1.5)],
        aggregate: Aggregate::Mean,
        iterations: 4,
        repeats: 1,
        seed: 3,
        rate_hz: 1000.0,
        held_out: 1,
        workers: 2,
    };
    assert!(cfg.evaluate(start, &cfg.training()).is_err());
    let t = tune(&cfg).unwrap();
    assert!(t.before.is_none());
    assert!(t.trace.iter().any(|s| s.fault.is_some()), "{:?}", t.trace);
    assert!(t.values[0] > 20.0);
    let all: Vec<Variant> = t.training.iter().chain(&t.held).cloned().collect();
    assert!(cfg.evaluate(t.gains, &all).is_ok());
    for s in t.trace.iter().filter(|s| s.fault.is_some()) {
        assert_ne!(s.values, t.values);
    }
}
