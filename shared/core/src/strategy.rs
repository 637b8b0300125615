//! The triangle method (thesis 3.5.1, tables 3.1-3.3) generalised to any number of free
//! drones, and the exit triangles of the backtrack (table 3.4, figure 3.26).
//!
//! # The general rule
//!
//! When drone `i` flies straight from `P_i` to `C*_i` while a neighbour of its tether stays at
//! a point `Q`, the tether sweeps exactly the triangle `(Q, P_i, C*_i)`. A move order of the
//! `NF` free drones therefore needs, for every tether between two free drones `j` and `j+1`,
//! either `{P_j P_{j+1} C_j, C_j P_{j+1} C_{j+1}}` (drone `j` moves first) or
//! `{P_j P_{j+1} C_{j+1}, P_j C_j C_{j+1}}` (drone `j+1` first), and, for the tether from drone
//! `NF` to the first held drone (or the GS when `NF = Nd`), the terminal triangle
//! `P_{NF+1} P_NF C_NF`. These are the four triangles of each group `G_j` and the terminal one
//! of 3.5.1. Only the relative order of consecutive free drones matters, so there are
//! `2^(NF-1)` distinct strategies; each is named by its lexicographically smallest move order
//! (`d1t1-d3t3-d2t2` rather than `d3t3-d1t1-d2t2`: they sweep the same triangles, the thesis's
//! "any other combination ... occupies the same space"). Direct follow needs all `4(NF-1) + 1`
//! triangles. For `NF <= 3` this reproduces tables 3.1 and 3.2 and the strategies of table 3.3,
//! plus `d3t3-d2t2-d1t1` for `NF = 3`, which the thesis does not list (see `docs/strategies.md`).

use crate::Vec2;
use crate::geometry::any_in_triangle;
use serde::{Deserialize, Serialize};

/// A point of the triangle method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Vertex {
    /// Current position of drone i (1-based; `P(0)` is the ground station).
    P(usize),
    /// Target C*_i of drone i (1-based).
    C(usize),
}

/// A triangle by its vertices.
pub type Tri = [Vertex; 3];

/// Drone `d` (0-based) flies to its target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Move(pub usize);

/// A strategy of table 3.3, generalised.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Strategy {
    /// The first phase: path following from the GS (3.4.2).
    PathFollow,
    /// Every free drone flies to its target at once (`direct_follow_NF`).
    DirectFollow(usize),
    /// The free drones fly one after the other in this order (`d2t2-d1t1`, ...).
    Sequence(Vec<Move>),
    /// Backtrack the free drones (`backtrack_NF`).
    Backtrack(usize),
}

impl Strategy {
    /// The name used in the summary.
    pub fn name(&self) -> String {
        match self {
            Strategy::PathFollow => "path_follow".into(),
            Strategy::DirectFollow(n) => format!("direct_follow_{n}"),
            Strategy::Backtrack(n) => format!("backtrack_{n}"),
            Strategy::Sequence(m) => m
                .iter()
                .map(|Move(d)| format!("d{}t{}", d + 1, d + 1))
                .collect::<Vec<_>>()
                .join("-"),
        }
    }

    /// The name without its drone numbers (`backtrack_2` -> `backtrack`, `d2t2-d1t1` ->
    /// `sequence`), to group runs by.
    pub fn family(&self) -> &'static str {
        match self {
            Strategy::PathFollow => "path_follow",
            Strategy::DirectFollow(_) => "direct_follow",
            Strategy::Sequence(_) => "sequence",
            Strategy::Backtrack(_) => "backtrack",
        }
    }

    /// The strategy a name ([`Strategy::name`]) stands for; `None` for any other text (the
    /// records and messages carry the name; `none`, a target without a plan, is no strategy).
    pub fn from_name(name: &str) -> Option<Strategy> {
        let number = |t: &str| t.parse::<usize>().ok().filter(|n| *n >= 1);
        if name == "path_follow" {
            return Some(Strategy::PathFollow);
        }
        if let Some(n) = name.strip_prefix("direct_follow_") {
            return number(n).map(Strategy::DirectFollow);
        }
        if let Some(n) = name.strip_prefix("backtrack_") {
            return number(n).map(Strategy::Backtrack);
        }
        let moves = name
            .split('-')
            .map(|m| {
                let (d, t) = m.strip_prefix('d')?.split_once('t')?;
                (d == t).then_some(())?;
                number(d).map(|d| Move(d - 1))
            })
            .collect::<Option<Vec<Move>>>()?;
        Some(Strategy::Sequence(moves))
    }
}

impl std::fmt::Display for Strategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

/// The name a phase record gives a strategy: its [`Strategy::name`], or `none` for a target
/// without a plan.
pub fn name_or_none(strategy: &Option<Strategy>) -> String {
    strategy
        .as_ref()
        .map_or_else(|| "none".into(), Strategy::name)
}

/// The name a tick record gives a strategy: its [`Strategy::name`], or `""` on a tick without
/// a directive.
pub fn name_or_empty(strategy: &Option<Strategy>) -> String {
    strategy.as_ref().map_or_else(String::new, Strategy::name)
}

/// Serde of an optional strategy as its name in the records and messages (`with =
/// "crate::strategy::by_name"`): a [`Strategy::name`], `""` for `None` (a tick without a
/// directive), reading `none` (a phase without a plan) as `None` too.
pub mod by_name {
    use super::Strategy;
    use serde::{Deserialize, Deserializer, Serializer};

    /// Writes the name, `""` for `None`.
    pub fn serialize<S: Serializer>(s: &Option<Strategy>, out: S) -> Result<S::Ok, S::Error> {
        out.serialize_str(&super::name_or_empty(s))
    }

    /// Reads a name; `""` and `none` are `None`, any other text that names no strategy is an
    /// error.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Strategy>, D::Error> {
        let name = String::deserialize(d)?;
        if name.is_empty() || name == "none" {
            return Ok(None);
        }
        Strategy::from_name(&name)
            .map(Some)
            .ok_or_else(|| serde::de::Error::custom(format!("`{name}` names no strategy")))
    }
}

/// Serde of a phase record's strategy (`with = "crate::strategy::none_by_name"`): as
/// [`by_name`], with `None` written `none`.
pub mod none_by_name {
    use super::Strategy;
    use serde::{Deserializer, Serializer};

    /// Writes the name, `none` for `None`.
    pub fn serialize<S: Serializer>(s: &Option<Strategy>, out: S) -> Result<S::Ok, S::Error> {
        out.serialize_str(&super::name_or_none(s))
    }

    /// As [`super::by_name::deserialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Strategy>, D::Error> {
        super::by_name::deserialize(d)
    }
}

/// The triangles of direct follow for `nf` free drones: the groups `G_1 .. G_{nf-1}` (four
/// each, in the order of table 3.2) and the terminal one. With `nf = nd` the terminal vertex
/// is the GS `P(0)`.
pub fn direct_triangles(nf: usize, nd: usize) -> Vec<Tri> {
    use Vertex::{C, P};
    let mut out = Vec::new();
    for j in 1..nf {
        out.push([P(j), P(j + 1), C(j)]);
        out.push([P(j + 1), C(j), C(j + 1)]);
        out.push([P(j), P(j + 1), C(j + 1)]);
        out.push([P(j), C(j), C(j + 1)]);
    }
    out.push(terminal(nf, nd));
    out
}

fn terminal(nf: usize, nd: usize) -> Tri {
    let anchor = if nf >= nd { 0 } else { nf + 1 };
    [Vertex::P(anchor), Vertex::P(nf), Vertex::C(nf)]
}

/// The triangles a move order sweeps (1-based drones in `order`, a permutation of `1..=nf`).
pub fn order_triangles(order: &[usize], nd: usize) -> Vec<Tri> {
    use Vertex::{C, P};
    let nf = order.len();
    let rank = |d: usize| order.iter().position(|&x| x == d).unwrap_or(usize::MAX);
    let mut out = Vec::new();
    for j in 1..nf {
        if rank(j) < rank(j + 1) {
            out.push([P(j), P(j + 1), C(j)]);
            out.push([C(j), P(j + 1), C(j + 1)]);
        } else {
            out.push([P(j), P(j + 1), C(j + 1)]);
            out.push([P(j), C(j), C(j + 1)]);
        }
    }
    out.push(terminal(nf, nd));
    out
}

/// The distinct move orders for `nf` free drones, 1-based, one per pattern of "which of two
/// consecutive drones moves first", in the preference order used by [`choose`]: the thesis's
/// orders first (by pattern, leader-first patterns before others), each named by its
/// lexicographically smallest order.
pub fn move_orders(nf: usize) -> Vec<Vec<usize>> {
    if nf <= 1 {
        return Vec::new();
    }
    let mut out = Vec::new();
    // Pattern bit j-1 set: drone j+1 moves before drone j.
    let patterns = 1usize << (nf - 1);
    for bits in 0..patterns {
        out.push(smallest_order(nf, bits));
    }
    // Preference: lexicographic order of the representative orders, which puts the thesis's
    // d1t1-d2t2-d3t3, d1t1-d3t3-d2t2, d2t2-d1t1-d3t3 first for NF = 3.
    out.sort();
    out
}

/// Lexicographically smallest permutation of `1..=nf` where, for each `j`, `j+1` precedes `j`
/// iff bit `j-1` of `bits` is set. Greedy topological sort with the smallest available drone.
fn smallest_order(nf: usize, bits: usize) -> Vec<usize> {
    let before = |a: usize, b: usize| -> bool {
        // a must precede b (they are consecutive).
        if b == a + 1 {
            bits & (1 << (a - 1)) == 0
        } else if a == b + 1 {
            bits & (1 << (b - 1)) != 0
        } else {
            false
        }
    };
    let mut placed = vec![false; nf + 1];
    let mut order = Vec::with_capacity(nf);
    for _ in 0..nf {
        let next = (1..=nf).find(|&d| {
            !placed[d]
                && (d == 1 || placed[d - 1] || !before(d - 1, d))
                && (d == nf || placed[d + 1] || !before(d + 1, d))
        });
        let Some(d) = next else { break };
        placed[d] = true;
        order.push(d);
    }
    order
}

/// Resolves a vertex to a point.
pub fn point(v: Vertex, positions: &[Vec2], targets: &[Vec2], gs: Vec2) -> Vec2 {
    match v {
        Vertex::P(0) => gs,
        Vertex::P(i) => positions[i - 1],
        Vertex::C(i) => targets[i - 1],
    }
}

/// True if no reading lies in the closed triangle.
pub fn triangle_free(
    t: &Tri,
    positions: &[Vec2],
    targets: &[Vec2],
    gs: Vec2,
    hits: &[Vec2],
) -> bool {
    let a = point(t[0], positions, targets, gs);
    let b = point(t[1], positions, targets, gs);
    let c = point(t[2], positions, targets, gs);
    !any_in_triangle(hits, a, b, c)
}

/// Inputs of the strategy choice.
#[derive(Clone, Copy, Debug)]
pub struct ChoiceInput<'a> {
    /// Current positions, leader first.
    pub positions: &'a [Vec2],
    /// The new configuration C*, leader first.
    pub targets: &'a [Vec2],
    /// Ground-station position.
    pub ground_station: Vec2,
    /// Free drones NF of the replanning solution.
    pub free: usize,
    /// Current readings not at max range (L_n).
    pub hits: &'a [Vec2],
    /// Maximum tether length, m: a move order is taken only if no tether would need more
    /// between moves ([`order_stretches_no_tether`]).
    pub tether_max: f64,
}

/// True if, after every move of `order` (1-based drones, each flying from `P_d` to `C*_d` while
/// the others hold), every tether spans at most `tether_max`: between consecutive drones, and
/// from the last drone to the GS. The distance from a held neighbour is convex along the
/// straight move, so the configurations between moves bound it. Ours: the triangle method
/// sweeps the tethers' areas but not their lengths. A leader sent first to a C*_1 more than
/// `tether_max` from P_2 stops short of it, at full tether, for good.
pub fn order_stretches_no_tether(order: &[usize], input: &ChoiceInput<'_>) -> bool {
    let mut at: Vec<Vec2> = input.positions.to_vec();
    let fits = |at: &[Vec2]| {
        at.windows(2)
            .all(|w| (w[0] - w[1]).norm() <= input.tether_max)
            && at
                .last()
                .is_none_or(|&p| (p - input.ground_station).norm() <= input.tether_max)
    };
    for &d in order {
        let (Some(slot), Some(&c)) = (at.get_mut(d - 1), input.targets.get(d - 1)) else {
            return false;
        };
        *slot = c;
        if !fits(&at) {
            return false;
        }
    }
    true
}

/// The strategy choice of 3.5.1: direct follow if every triangle is free, else the first move
/// order whose triangles are free (and, ours, that stretches no tether beyond `tether_max`
/// between its moves), else backtrack.
pub fn choose(input: &ChoiceInput<'_>) -> Strategy {
    let nd = input.positions.len();
    let nf = input.free.clamp(1, nd.max(1));
    // The 2^(NF-1) move orders share at most 4 (NF - 1) + 1 distinct triangles: each is
    // tested against the readings once.
    let known = std::cell::RefCell::new(rustc_hash::FxHashMap::<Tri, bool>::default());
    let free = |t: &Tri| {
        if let Some(&f) = known.borrow().get(t) {
            return f;
        }
        let f = triangle_free(
            t,
            input.positions,
            input.targets,
            input.ground_station,
            input.hits,
        );
        known.borrow_mut().insert(*t, f);
        f
    };
    if direct_triangles(nf, nd).iter().all(free) {
        return Strategy::DirectFollow(nf);
    }
    for order in move_orders(nf) {
        if order_triangles(&order, nd).iter().all(free) && order_stretches_no_tether(&order, input)
        {
            return Strategy::Sequence(order.iter().map(|&d| Move(d - 1)).collect());
        }
    }
    Strategy::Backtrack(nf)
}

/// The exit triangles of `backtrack_NF` (table 3.4): `T_E = (P1, P_j, C*_j)` for `j = 2..=NF`.
/// Returns the 0-based index of the first drone `j` whose triangle is free (the leader can
/// reach `C*_j`), or `None`.
pub fn exit_triangle(
    positions: &[Vec2],
    targets: &[Vec2],
    free: usize,
    hits: &[Vec2],
) -> Option<usize> {
    let nd = positions.len();
    (2..=free.min(nd)).find_map(|j| {
        let t = [Vertex::P(1), Vertex::P(j), Vertex::C(j)];
        triangle_free(&t, positions, targets, Vec2::zeros(), hits).then_some(j - 1)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every strategy's name reads back as the strategy; other text reads as none.
    #[test]
    fn families_and_record_names() {
        let family = |n: &str| Strategy::from_name(n).map(|s| s.family());
        assert_eq!(family("backtrack_2"), Some("backtrack"));
        assert_eq!(family("direct_follow_3"), Some("direct_follow"));
        assert_eq!(family("path_follow"), Some("path_follow"));
        assert_eq!(family("d2t2-d1t1"), Some("sequence"));
        #[derive(Serialize, Deserialize, PartialEq, Debug)]
        struct Rec {
            #[serde(with = "by_name")]
            tick: Option<Strategy>,
            #[serde(with = "none_by_name")]
            phase: Option<Strategy>,
        }
        let r = Rec {
            tick: Some(Strategy::Sequence(vec![Move(1), Move(0)])),
            phase: None,
        };
        let text = serde_json::to_string(&r).unwrap_or_default();
        assert_eq!(text, r#"{"tick":"d2t2-d1t1","phase":"none"}"#);
        assert_eq!(serde_json::from_str::<Rec>(&text).ok(), Some(r));
        let empty: Option<Rec> = serde_json::from_str(r#"{"tick":"","phase":"backtrack_3"}"#).ok();
        assert_eq!(
            empty,
            Some(Rec {
                tick: None,
                phase: Some(Strategy::Backtrack(3))
            })
        );
        assert!(serde_json::from_str::<Rec>(r#"{"tick":"fly","phase":"none"}"#).is_err());
    }

    #[test]
    fn strategy_names_read_back() {
        let all = [
            Strategy::PathFollow,
            Strategy::DirectFollow(3),
            Strategy::Backtrack(12),
            Strategy::Sequence(vec![Move(1), Move(0)]),
            Strategy::Sequence(vec![Move(9)]),
        ];
        for s in all {
            assert_eq!(
                Strategy::from_name(&s.name()),
                Some(s.clone()),
                "{}",
                s.name()
            );
        }
        for bad in [
            "none",
            "",
            "backtrack_",
            "backtrack_0",
            "d2t1",
            "d2t2-",
            "follow",
            "d0t0",
        ] {
            assert_eq!(Strategy::from_name(bad), None, "{bad}");
        }
    }
    use Vertex::{C, P};
    use std::collections::BTreeSet;

    fn set(ts: &[Tri]) -> BTreeSet<BTreeSet<Vertex>> {
        ts.iter().map(|t| t.iter().copied().collect()).collect()
    }

    #[test]
    fn direct_triangles_reproduce_table_3_1() {
        // Table 3.1 (NF = 2, Nd = 3).
        let table = [
            [P(1), C(1), C(2)],
            [P(1), P(2), C(2)],
            [P(2), C(1), C(2)],
            [C(1), P(1), P(2)],
            [P(2), C(2), P(3)],
        ];
        assert_eq!(set(&direct_triangles(2, 3)), set(&table));
    }

    #[test]
    fn direct_triangles_reproduce_table_3_2() {
        let table = [
            [P(1), P(2), C(1)],
            [P(2), C(1), C(2)],
            [P(2), P(3), C(2)],
            [P(3), C(3), C(2)],
            [P(2), C(2), C(3)],
            [P(3), P(2), C(3)],
            [P(2), P(1), C(2)],
            [P(1), C(1), C(2)],
            [P(3), P(0), C(3)],
        ];
        assert_eq!(set(&direct_triangles(3, 3)), set(&table));
        assert_eq!(direct_triangles(3, 3).len(), 2 * 3 + 3);
    }

    #[test]
    fn nf1_is_the_single_triangle_of_figure_3_12() {
        assert_eq!(set(&direct_triangles(1, 3)), set(&[[P(1), C(1), P(2)]]));
        assert!(move_orders(1).is_empty());
    }

    #[test]
    fn orders_reproduce_the_thesis_bullets() {
        // NF = 2: d1t1-d2t2 needs T3, T4, T5; d2t2-d1t1 needs T1, T2, T5 (table 3.1 labels).
        let t1 = [P(1), C(1), C(2)];
        let t2 = [P(1), P(2), C(2)];
        let t3 = [P(2), C(1), C(2)];
        let t4 = [C(1), P(1), P(2)];
        let t5 = [P(2), C(2), P(3)];
        assert_eq!(set(&order_triangles(&[1, 2], 3)), set(&[t3, t4, t5]));
        assert_eq!(set(&order_triangles(&[2, 1], 3)), set(&[t1, t2, t5]));
        // NF = 3 with table 3.2 labels.
        let tt = direct_triangles(3, 3);
        let lab = |k: usize| -> Tri {
            [
                [P(1), P(2), C(1)],
                [P(2), C(1), C(2)],
                [P(2), P(3), C(2)],
                [P(3), C(3), C(2)],
                [P(2), C(2), C(3)],
                [P(3), P(2), C(3)],
                [P(2), P(1), C(2)],
                [P(1), C(1), C(2)],
                [P(3), P(0), C(3)],
            ][k - 1]
        };
        assert_eq!(tt.len(), 9);
        assert_eq!(
            set(&order_triangles(&[1, 2, 3], 3)),
            set(&[lab(1), lab(2), lab(3), lab(4), lab(9)])
        );
        assert_eq!(
            set(&order_triangles(&[1, 3, 2], 3)),
            set(&[lab(1), lab(2), lab(5), lab(6), lab(9)])
        );
        // The thesis writes T6 for the last move of d2t2-d1t1-d3t3; the tether swept when drone
        // 3 moves with drone 2 already at C*_2 is (C2, P3, C3) = T4 (docs/strategies.md).
        assert_eq!(
            set(&order_triangles(&[2, 1, 3], 3)),
            set(&[lab(3), lab(4), lab(7), lab(8), lab(9)])
        );
    }

    #[test]
    fn table_3_3_strategies_are_generated() {
        let names = |nf: usize| -> Vec<String> {
            move_orders(nf)
                .iter()
                .map(|o| Strategy::Sequence(o.iter().map(|&d| Move(d - 1)).collect()).name())
                .collect()
        };
        assert_eq!(names(2), vec!["d1t1-d2t2", "d2t2-d1t1"]);
        let n3 = names(3);
        assert_eq!(
            &n3[..3],
            &["d1t1-d2t2-d3t3", "d1t1-d3t3-d2t2", "d2t2-d1t1-d3t3"]
        );
        assert_eq!(n3.len(), 4);
        assert_eq!(n3[3], "d3t3-d2t2-d1t1");
        assert_eq!(move_orders(5).len(), 16);
        assert_eq!(Strategy::DirectFollow(3).name(), "direct_follow_3");
        assert_eq!(Strategy::Backtrack(3).name(), "backtrack_3");
    }

    #[test]
    fn every_order_is_a_valid_permutation_with_distinct_sweeps() {
        for nf in 2..=6 {
            let orders = move_orders(nf);
            let mut seen = BTreeSet::new();
            for o in &orders {
                let mut s = o.clone();
                s.sort();
                assert_eq!(s, (1..=nf).collect::<Vec<_>>());
                assert!(seen.insert(set(&order_triangles(o, nf + 1))));
            }
            // Every permutation sweeps one of the generated sets.
            let mut perm: Vec<usize> = (1..=nf).collect();
            loop {
                assert!(seen.contains(&set(&order_triangles(&perm, nf + 1))));
                if !next_permutation(&mut perm) {
                    break;
                }
            }
        }
    }

    fn next_permutation(v: &mut [usize]) -> bool {
        let Some(i) = (1..v.len()).rev().find(|&i| v[i - 1] < v[i]) else {
            return false;
        };
        let j = (i..v.len()).rev().find(|&j| v[j] > v[i - 1]).unwrap_or(i);
        v.swap(i - 1, j);
        v[i..].reverse();
        true
    }

    /// Leader first would need 6.7 m of tether to P_2 (tether_max 5); drone 2 first never
    /// more than 4.3 m.
    #[test]
    fn a_move_order_that_stretches_a_tether_is_ruled_out() {
        let pos = [Vec2::new(6.0, 0.0), Vec2::new(3.0, 0.0)];
        let tgt = [Vec2::new(6.0, 6.0), Vec2::new(3.0, 3.0)];
        let input = ChoiceInput {
            positions: &pos,
            targets: &tgt,
            ground_station: Vec2::zeros(),
            free: 2,
            hits: &[],
            tether_max: 5.0,
        };
        assert!(!order_stretches_no_tether(&[1, 2], &input));
        assert!(order_stretches_no_tether(&[2, 1], &input));
        // The GS tether counts too: C*_2 at 6 m from the GS.
        let far = [Vec2::new(6.0, 6.0), Vec2::new(0.0, 6.0)];
        let input = ChoiceInput {
            targets: &far,
            ..input
        };
        assert!(!order_stretches_no_tether(&[2, 1], &input));
    }

    #[test]
    fn choice_follows_the_free_triangles() {
        // C*_2 tucked between P1 and P2: the quadrilateral P1 C1 C2 P2 is not convex, so the two
        // move orders sweep different regions.
        let pos = [
            Vec2::new(4.0, 0.0),
            Vec2::new(2.0, 0.0),
            Vec2::new(0.0, 2.0),
        ];
        let tgt = [
            Vec2::new(4.0, 3.0),
            Vec2::new(3.5, 1.0),
            Vec2::new(0.0, 2.0),
        ];
        let choose_with = |hits: &[Vec2]| {
            choose(&ChoiceInput {
                positions: &pos,
                targets: &tgt,
                ground_station: Vec2::zeros(),
                free: 2,
                hits,
                tether_max: 8.0,
            })
        };
        assert_eq!(choose_with(&[]), Strategy::DirectFollow(2));
        // Only in T(C1, P2, C2): blocks direct follow and d1t1-d2t2, not d2t2-d1t1.
        assert_eq!(choose_with(&[Vec2::new(3.2, 1.5)]).name(), "d2t2-d1t1");
        // Also in T(P1, C1, C2): both orders blocked.
        assert_eq!(
            choose_with(&[Vec2::new(3.2, 1.5), Vec2::new(3.85, 1.5)]),
            Strategy::Backtrack(2)
        );
        // A tether_max below |C*_2 - P_3| = 3.64 m rules d2t2-d1t1 out: backtrack.
        let short = choose(&ChoiceInput {
            positions: &pos,
            targets: &tgt,
            ground_station: Vec2::zeros(),
            free: 2,
            hits: &[Vec2::new(3.2, 1.5)],
            tether_max: 3.5,
        });
        assert_eq!(short, Strategy::Backtrack(2));
        // Exit triangle (P1, P2, C2) of a backtrack.
        assert_eq!(exit_triangle(&pos, &tgt, 2, &[]), Some(1));
        assert_eq!(exit_triangle(&pos, &tgt, 2, &[Vec2::new(3.0, 0.3)]), None);
    }
}
