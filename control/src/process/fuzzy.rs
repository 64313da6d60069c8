//! The fuzzy part of the self-tuning PID (note section 6; paper section 3, Figure 4): seven
//! linguistic sets on the normalised universe `[-3, 3]`, the three published 7x7 rule tables,
//! product inference and weighted-average (singleton centroid) defuzzification.

/// The seven linguistic values, in order from negative big to positive big.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ling {
    NB,
    NM,
    NS,
    ZO,
    PS,
    PM,
    PB,
}

use Ling::*;

impl Ling {
    /// All sets in order.
    pub const ALL: [Ling; 7] = [NB, NM, NS, ZO, PS, PM, PB];

    /// Centre of the set on the normalised universe: NB -3, ..., ZO 0, ..., PB 3.
    pub fn centre(self) -> f64 {
        self as i32 as f64 - 3.0
    }
}

/// Number of linguistic sets per input.
pub const SETS: usize = 7;

/// A 7x7 rule table: rows `e = NB..PB`, columns `ec = NB..PB`.
pub type RuleTable = [[Ling; SETS]; SETS];

/// The published dKp table (note section 6).
pub const DKP_RULES: RuleTable = [
    [PB, PB, PM, PM, PS, ZO, ZO],
    [PB, PB, PM, PS, PS, ZO, NS],
    [PM, PM, PM, PS, ZO, NS, NS],
    [PM, PM, PS, ZO, NS, NM, NM],
    [PS, PS, ZO, NS, NS, NM, NM],
    [PS, ZO, NS, NM, NM, NM, NB],
    [ZO, ZO, NM, NM, NM, NB, NB],
];

/// The published dKi table (note section 6).
pub const DKI_RULES: RuleTable = [
    [NB, NB, NM, NM, NS, ZO, ZO],
    [NB, NB, NM, NS, NS, ZO, ZO],
    [NB, NM, NS, NS, ZO, PS, PS],
    [NM, NM, NS, ZO, PS, PM, PM],
    [NM, NS, ZO, PS, PS, PM, PB],
    [ZO, ZO, PS, PS, PM, PB, PB],
    [ZO, ZO, PS, PM, PM, PB, PB],
];

/// The published dKd table (note section 6).
pub const DKD_RULES: RuleTable = [
    [PS, NS, NB, NB, NB, NM, PS],
    [PS, NS, NB, NM, NM, NS, ZO],
    [ZO, NS, NM, NM, NS, NS, ZO],
    [ZO, NS, NS, NS, NS, NS, ZO],
    [ZO, ZO, ZO, ZO, ZO, ZO, ZO],
    [PB, NS, PS, PS, PS, PS, PB],
    [PB, PM, PM, PM, PS, PS, PB],
];

/// Membership degrees of `x` (normalised, clamped to `[-3, 3]`) in the seven sets: triangles of
/// half-width 1 centred on -3..3, with the outer two acting as z/s shoulders (NB is 1 for every
/// `x <= -3`, PB for every `x >= 3`). At most two neighbouring sets are non-zero and the degrees
/// always sum to 1.
pub fn memberships(x: f64) -> [f64; SETS] {
    let x = if x.is_nan() { 0.0 } else { x.clamp(-3.0, 3.0) };
    let mut mu = [0.0; SETS];
    let pos = x + 3.0; // in [0, 6]
    let lo = (pos.floor() as usize).min(SETS - 2);
    let frac = pos - lo as f64;
    mu[lo] = 1.0 - frac;
    mu[lo + 1] = frac;
    mu
}

/// Firing strengths `w_ij = mu_i(e) mu_j(ec)` of the 49 rules (product t-norm); they sum to 1.
pub fn firing_strengths(e_norm: f64, ec_norm: f64) -> [[f64; SETS]; SETS] {
    let me = memberships(e_norm);
    let mc = memberships(ec_norm);
    let mut w = [[0.0; SETS]; SETS];
    for (i, row) in w.iter_mut().enumerate() {
        for (j, wij) in row.iter_mut().enumerate() {
            *wij = me[i] * mc[j];
        }
    }
    w
}

/// Weighted-average defuzzification `sum w_ij c_ij / sum w_ij` over rule consequents `c`
/// (singletons on the normalised output universe); the centroid of singleton consequents.
pub fn defuzzify(w: &[[f64; SETS]; SETS], consequents: &[[f64; SETS]; SETS]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for (wr, cr) in w.iter().zip(consequents) {
        for (wij, cij) in wr.iter().zip(cr) {
            num += wij * cij;
            den += wij;
        }
    }
    if den > 0.0 {
        num / den
    } else {
        0.0
    }
}

/// The consequents of a table as singleton values (set centres).
pub fn table_centres(table: &RuleTable) -> [[f64; SETS]; SETS] {
    table.map(|row| row.map(Ling::centre))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(rows: &str) -> RuleTable {
        let mut t = [[ZO; SETS]; SETS];
        for (i, row) in rows.split('/').enumerate() {
            for (j, tok) in row.split_whitespace().enumerate() {
                t[i][j] = match tok {
                    "NB" => NB,
                    "NM" => NM,
                    "NS" => NS,
                    "ZO" => ZO,
                    "PS" => PS,
                    "PM" => PM,
                    "PB" => PB,
                    other => panic!("unknown set {other}"),
                };
            }
        }
        t
    }

    /// Issue 4: the rule tables are the published ones, compared against the note's text
    /// (rows e = NB..PB separated by '/', columns ec = NB..PB), copied verbatim.
    #[test]
    fn rule_tables_are_the_published_ones() {
        let dkp = "PB PB PM PM PS ZO ZO / PB PB PM PS PS ZO NS / PM PM PM PS ZO NS NS / PM PM PS ZO NS NM NM / PS PS ZO NS NS NM NM / PS ZO NS NM NM NM NB / ZO ZO NM NM NM NB NB";
        let dki = "NB NB NM NM NS ZO ZO / NB NB NM NS NS ZO ZO / NB NM NS NS ZO PS PS / NM NM NS ZO PS PM PM / NM NS ZO PS PS PM PB / ZO ZO PS PS PM PB PB / ZO ZO PS PM PM PB PB";
        let dkd = "PS NS NB NB NB NM PS / PS NS NB NM NM NS ZO / ZO NS NM NM NS NS ZO / ZO NS NS NS NS NS ZO / ZO ZO ZO ZO ZO ZO ZO / PB NS PS PS PS PS PB / PB PM PM PM PS PS PB";
        assert_eq!(DKP_RULES, parse(dkp));
        assert_eq!(DKI_RULES, parse(dki));
        assert_eq!(DKD_RULES, parse(dkd));
    }

    /// Issue 4: membership degrees sum to 1 over (and beyond) the input range.
    #[test]
    fn memberships_sum_to_one_over_the_input_range() {
        for k in -4000..=4000 {
            let x = k as f64 * 1e-3;
            let mu = memberships(x);
            let sum: f64 = mu.iter().sum();
            assert!((sum - 1.0).abs() < 1e-12, "x {x}: sum {sum}");
            assert!(mu.iter().all(|m| (0.0..=1.0).contains(m)));
            assert!(mu.iter().filter(|m| **m > 0.0).count() <= 2);
        }
        assert_eq!(memberships(-3.0)[0], 1.0);
        assert_eq!(memberships(-7.0)[0], 1.0);
        assert_eq!(memberships(3.0)[6], 1.0);
        assert_eq!(memberships(0.0)[3], 1.0);
        assert_eq!(memberships(0.25)[3], 0.75);
        assert_eq!(memberships(0.25)[4], 0.25);
    }

    /// At the centre of a rule the defuzzified output is that rule's consequent, and between
    /// rules it interpolates.
    #[test]
    fn defuzzification_reproduces_the_table_at_rule_centres() {
        let c = table_centres(&DKP_RULES);
        for (i, li) in Ling::ALL.iter().enumerate() {
            for (j, lj) in Ling::ALL.iter().enumerate() {
                let w = firing_strengths(li.centre(), lj.centre());
                assert_eq!(defuzzify(&w, &c), DKP_RULES[i][j].centre());
            }
        }
        // halfway between e = ZO and e = PS at ec = ZO: (ZO + NS) / 2
        let w = firing_strengths(0.5, 0.0);
        assert!((defuzzify(&w, &c) - (-0.5)).abs() < 1e-12);
    }
}
