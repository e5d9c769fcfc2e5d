//! The bound's maximum over the box and the path by interval branch and bound: an
//! upper bound guaranteed to contain the true maximum of `(|p̃| + extras + ε)/F`, and
//! the best point found (a lower bound).
//!
//! **Domain.** A leg's parameter box (m, b, k, F, M), the state errors `dv ∈ [−U, U]`,
//! `dx ∈ [−X, X]` of the reaching allowance, and the path's control steps (the law
//! acts at them; a block of steps is the hull of their set-points, exact, not
//! interpolated).
//!
//! **The enclosure.** `p̃ = f N − T` with `f = F/F₀`, the nominal force the law
//! cancels `N = b₀ v + k₀ x + M₀ g + m₀ R` and the force the true plant needs
//! `T = b v + k x + M g + m R`, `v = v_d + dv`, `x = x_d + dx`,
//! `R = ẍ_d − λ_P dv − λ_I dx` (`Q − λ_P v − λ_I x`). Divided by `F`, with
//! `c_q = q₀/F₀ − q/F` for each of `b, k, m, M`,
//! `p̃/F = c_b v_d + c_k x_d + c_M g + c_m ẍ_d + (c_b − λ_P c_m) dv + (c_k − λ_I c_m) dx`:
//! every path variable and state error appears once, so for fixed parameters the
//! interval is exact over the hull of a block's set-points; what it overestimates is
//! the parameters' repeated appearance (through `1/F` and the `c_q`) and the hull's
//! loss of which set-points go together, both of which shrink with the cell. The friction allowance at the
//! cell is `(F_s + c (|M ℓ − k x| + A))/F` with the Coulomb term's residual
//! ([`super::residual_friction`]: `max(U/F + F̂_c tanh(ε_v/w)/F₀, F̂_c/F₀ − F_c,lo/F)`), increasing in the load and the term, so
//! its upper end is at the load's upper end; the estimate's share is
//! `(|b₀ − m₀λ_P| ε_v + |k₀ − m₀λ_I| ε_x)/F₀` and the rest `(A + ε)/F`.
//!
//! **Rounding.** Every interval operation rounds its ends outward by one ulp
//! (`next_down`/`next_up`), so that the enclosure holds in floating point.
//!
//! **Search.** Cells are kept in a priority queue by their upper bound; the top cell
//! is split along the dimension (a block of steps, a parameter, a state error) whose
//! halves have the smallest larger upper bound (every third split, or when no single
//! split lowers it, along the relatively widest dimension instead, so that every
//! dimension shrinks in turn), and each cell's middle step at its
//! parameter corners and state-error ends is evaluated exactly (the lower bound). It
//! stops when the top upper bound is within a relative 1e-6 of the best point, or
//! after [`MAX_CELLS`] cells; the certified value is the top upper bound either way.

use super::{friction_worst, parts_at, Allowances, Bound, Interval, LegBox, Surface};
use crate::model::trajectory::Setpoints;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// The search starts from blocks of `2^START_LEVEL` steps.
const START_LEVEL: usize = 6;

/// The most cells the search splits before it stops with the bound it has.
pub const MAX_CELLS: usize = 200_000;

/// The certified maximum of the bound and what checks it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, schemars::JsonSchema)]
pub struct Certified {
    /// An upper bound on `max (|p̃| + extras + ε)/F` over the box, the state errors
    /// and the path (dimensionless).
    pub upper: f64,
    /// The best point the search evaluated: a lower bound.
    pub lower: f64,
    /// The vertex enumeration at every step (the bound as reported), beside it:
    /// `lower ≤ sampled ≤ upper` up to the search's tolerance.
    pub sampled: f64,
    /// Where the best point is: control step and leg (0-based).
    pub step: usize,
    pub leg: usize,
    /// Cells split.
    pub cells: usize,
    /// The top upper bound came within the tolerance of the best point.
    pub converged: bool,
}

/// An interval with outward rounding.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Iv {
    pub lo: f64,
    pub hi: f64,
}

impl Iv {
    pub fn new(lo: f64, hi: f64) -> Iv {
        Iv { lo, hi }
    }
    pub fn point(v: f64) -> Iv {
        Iv { lo: v, hi: v }
    }
    fn out(lo: f64, hi: f64) -> Iv {
        Iv {
            lo: lo.next_down(),
            hi: hi.next_up(),
        }
    }
    pub fn plus(self, o: Iv) -> Iv {
        Iv::out(self.lo + o.lo, self.hi + o.hi)
    }
    pub fn minus(self, o: Iv) -> Iv {
        Iv::out(self.lo - o.hi, self.hi - o.lo)
    }
    pub fn times(self, o: Iv) -> Iv {
        let p = [self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi];
        let lo = p.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = p.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Iv::out(lo, hi)
    }
    pub fn scale(self, c: f64) -> Iv {
        self.times(Iv::point(c))
    }
    /// `1/x` of an interval of positive numbers.
    pub fn recip(self) -> Iv {
        assert!(self.lo > 0.0, "recip of {self:?}");
        Iv::out(1.0 / self.hi, 1.0 / self.lo)
    }
    pub fn abs(self) -> Iv {
        if self.lo >= 0.0 {
            self
        } else if self.hi <= 0.0 {
            Iv::new(-self.hi, -self.lo)
        } else {
            Iv::new(0.0, (-self.lo).max(self.hi))
        }
    }
    pub fn hull(self, o: Iv) -> Iv {
        Iv::new(self.lo.min(o.lo), self.hi.max(o.hi))
    }
    fn mid(self) -> f64 {
        0.5 * (self.lo + self.hi)
    }
    fn halves(self) -> (Iv, Iv) {
        let m = self.mid();
        (Iv::new(self.lo, m), Iv::new(m, self.hi))
    }
}

/// `a + b` rounded up.
fn up(a: f64, b: f64) -> f64 {
    (a + b).next_up()
}

/// Hulls of the path `[x_d, v_d, a_d, ℓ]` of one leg over dyadic blocks of steps:
/// `levels[l][j]` covers steps `j 2^l .. (j + 1) 2^l`.
struct Tree {
    levels: Vec<Vec<[Iv; 4]>>,
    n: usize,
}

impl Tree {
    fn new(sp: &Setpoints, leg: usize) -> Tree {
        let n = sp.len();
        let base: Vec<[Iv; 4]> = (0..n)
            .map(|k| {
                [
                    Iv::point(sp.x_d[k][leg]),
                    Iv::point(sp.v_d[k][leg]),
                    Iv::point(sp.a_d[k][leg]),
                    Iv::point(sp.load_per_kg[k][leg]),
                ]
            })
            .collect();
        let mut levels = vec![base];
        while levels.last().unwrap().len() > 1 {
            let prev = levels.last().unwrap();
            let next = prev
                .chunks(2)
                .map(|c| match c {
                    [a, b] => std::array::from_fn(|q| a[q].hull(b[q])),
                    [a] => *a,
                    _ => unreachable!(),
                })
                .collect();
            levels.push(next);
        }
        Tree { levels, n }
    }
    fn root(&self) -> (usize, usize) {
        (self.levels.len() - 1, 0)
    }
    /// The steps of a block.
    fn span(&self, (l, j): (usize, usize)) -> (usize, usize) {
        let lo = j << l;
        (lo, ((j + 1) << l).min(self.n))
    }
}

/// A child cell: its block of steps and its dimensions.
type Child = ((usize, usize), [Iv; 7]);

#[derive(Clone, Copy, Debug)]
struct Cell {
    upper: f64,
    leg: usize,
    block: (usize, usize),
    /// m, b, k, F, M, dv, dx
    dims: [Iv; 7],
    /// Splits from the start cell.
    depth: u32,
}

impl PartialEq for Cell {
    fn eq(&self, o: &Self) -> bool {
        self.upper.total_cmp(&o.upper) == Ordering::Equal
    }
}
impl Eq for Cell {}
impl PartialOrd for Cell {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Cell {
    fn cmp(&self, o: &Self) -> Ordering {
        self.upper.total_cmp(&o.upper)
    }
}

struct Problem<'a> {
    legs: &'a [LegBox; 6],
    s: Surface,
    sp: &'a Setpoints,
    epsilon_n: f64,
    al: &'a Allowances,
    trees: Vec<Tree>,
}

impl Problem<'_> {
    /// An upper bound of the bound over a cell.
    fn upper(&self, leg: usize, block: (usize, usize), d: &[Iv; 7]) -> f64 {
        let lb = &self.legs[leg];
        let [m0, b0, k0, f0, pm0] = lb.nominal;
        let [xd, vd, ad, lpk] = self.trees[leg].levels[block.0][block.1];
        let [m, b, k, fm, pm, dv, dx] = *d;
        let (lp, li) = (self.s.lambda_p, self.s.lambda_i);
        let x = xd.plus(dx);
        let g = lpk.scale(-1.0);
        // p̃/F = c_b v + c_k x + c_M g + c_m R with c_q = q₀/F₀ − q/F: every state
        // variable once
        let inv_f = fm.recip();
        let inv_f0 = Iv::out(1.0 / f0, 1.0 / f0);
        let coef = |q0: f64, q: Iv| inv_f0.scale(q0).minus(q.times(inv_f));
        let (cb, ck, cm, cpm) = (coef(b0, b), coef(k0, k), coef(m0, m), coef(pm0, pm));
        let ratio = cb
            .times(vd)
            .plus(ck.times(xd))
            .plus(cpm.times(g))
            .plus(cm.times(ad))
            .plus(dv.times(cb.minus(cm.scale(lp))))
            .plus(dx.times(ck.minus(cm.scale(li))))
            .abs()
            .hi;
        let a = lb.disturbance_n;
        let mut extra = 0.0;
        if let Some(ft) = &self.al.box_friction {
            let (fs, c, fc_lo) = friction_worst(&lb.friction);
            // |M ℓ − k x| + A, then F_s + c L over F
            let load = up(pm.times(lpk).minus(k.times(x)).abs().hi, a);
            let near_rest = (up(fs, (c * load).next_up()) * inv_f.hi).next_up();
            extra = if ft.coulomb_model_n > 0.0 {
                let tanh = (ft.velocity_error_m_s / ft.coulomb_width_m_s)
                    .tanh()
                    .next_up()
                    .min(1.0);
                let term = (ft.coulomb_model_n * tanh / f0).next_up().next_up();
                let over = ((ft.coulomb_model_n / f0).next_up() - (fc_lo * inv_f.lo).next_down()).next_up();
                up(near_rest, term).max(over)
            } else {
                near_rest
            };
        }
        let estimate = (up(
            ((b0 - m0 * lp).abs() * self.al.estimate_velocity_m_s).next_up(),
            ((k0 - m0 * li).abs() * self.al.estimate_position_m).next_up(),
        ) / f0)
            .next_up()
            .next_up();
        let rest = (up(up(a, self.al.friction_n), self.epsilon_n) * inv_f.hi).next_up();
        up(up(up(ratio, extra), estimate), rest).next_up()
    }

    /// The best point of a cell: its middle step at its parameter corners and
    /// state-error ends, exactly; `(eta, step)`.
    fn lower(&self, leg: usize, block: (usize, usize), d: &[Iv; 7]) -> (f64, usize) {
        let lb = &self.legs[leg];
        let (lo, hi) = self.trees[leg].span(block);
        let k = (lo + hi) / 2;
        let path = super::path_at(self.sp, k, leg);
        let mut best = f64::NEG_INFINITY;
        for corner in 0..128u32 {
            let pick = |bit: u32| {
                let iv = d[bit as usize];
                if corner & (1 << bit) == 0 {
                    iv.lo
                } else {
                    iv.hi
                }
            };
            let params = [pick(0), pick(1), pick(2), pick(3), pick(4)];
            let parts = parts_at(lb, self.s, params, path, pick(6), pick(5), self.al);
            best = best.max((parts.p_tilde_abs() + self.epsilon_n) / params[3]);
        }
        (best, k)
    }
}

/// The certified maximum of the bound of [`super::eta_min_with`] for `legs`, `s`,
/// `sp`, `epsilon_n` and `al`, beside `sampled` (that function's result for them).
pub fn certify(
    legs: &[LegBox; 6],
    s: Surface,
    sp: &Setpoints,
    epsilon_n: f64,
    al: &Allowances,
    sampled: &Bound,
) -> Certified {
    let p = Problem {
        legs,
        s,
        sp,
        epsilon_n,
        al,
        trees: (0..6).map(|i| Tree::new(sp, i)).collect(),
    };
    let iv = |i: Interval| Iv::new(i.lo, i.hi);
    let mut heap = BinaryHeap::new();
    // the vertex enumeration's worst point is a point of the domain: a lower bound
    let mut lower = sampled.eta_min;
    let mut at = (sampled.step, sampled.leg);
    for (leg, lb) in legs.iter().enumerate() {
        let level = START_LEVEL.min(p.trees[leg].root().0);
        for j in 0..p.trees[leg].levels[level].len() {
            let block = (level, j);
            let dims = [
                iv(lb.m),
                iv(lb.b),
                iv(lb.k),
                iv(lb.f_max),
                iv(lb.payload_kg),
                Iv::new(-al.velocity_error_m_s, al.velocity_error_m_s),
                Iv::new(-al.position_error_m, al.position_error_m),
            ];
            let (l, k) = p.lower(leg, block, &dims);
            if l > lower {
                (lower, at) = (l, (k, leg));
            }
            let upper = p.upper(leg, block, &dims);
            if upper > lower {
                heap.push(Cell {
                    upper,
                    leg,
                    block,
                    dims,
                    depth: 0,
                });
            }
        }
    }
    let mut cells = 0;
    let converged;
    let upper = loop {
        let Some(top) = heap.pop() else {
            converged = true;
            break lower;
        };
        if top.upper <= lower + 1e-6 * lower.abs() || cells >= MAX_CELLS {
            converged = top.upper <= lower + 1e-6 * lower.abs();
            break top.upper.max(lower);
        }
        cells += 1;
        // the candidate splits: the block of steps, then each dimension of some width
        let mut options: Vec<[Child; 2]> = Vec::new();
        let (l, j) = top.block;
        if l > 0 {
            let tree = &p.trees[top.leg];
            let second = (l - 1, 2 * j + 1);
            if tree.span(second).0 < tree.n {
                options.push([((l - 1, 2 * j), top.dims), (second, top.dims)]);
            } else {
                // a block with one child: descend without splitting
                options.push([((l - 1, 2 * j), top.dims), ((l - 1, 2 * j), top.dims)]);
            }
        }
        for q in 0..7 {
            if top.dims[q].hi > top.dims[q].lo {
                let (a, b) = top.dims[q].halves();
                let (mut da, mut db) = (top.dims, top.dims);
                da[q] = a;
                db[q] = b;
                options.push([(top.block, da), (top.block, db)]);
            }
        }
        if options.is_empty() {
            // a point: its upper bound is as good as the enclosure gets
            converged = false;
            break top.upper.max(lower);
        }
        let scored: Vec<[f64; 2]> = options
            .iter()
            .map(|o| o.map(|(blk, d)| p.upper(top.leg, blk, &d)))
            .collect();
        let larger = |o: usize| scored[o][0].max(scored[o][1]);
        let mut pick = (0..options.len())
            .min_by(|&a, &b| larger(a).total_cmp(&larger(b)))
            .unwrap();
        if larger(pick) >= top.upper || top.depth % 3 == 2 {
            // every third split, or when no single split lowers the bound (the
            // overestimate needs two at once), split the relatively widest dimension:
            // a split that helps only a little is not taken again and again, and every
            // dimension shrinks in turn
            let tree = &p.trees[top.leg];
            let mut widths: Vec<f64> = Vec::new();
            if l > 0 {
                widths.push((1usize << l) as f64 / tree.n as f64);
            }
            for q in 0..7 {
                let d = top.dims[q];
                if d.hi > d.lo {
                    widths.push((d.hi - d.lo) / d.lo.abs().max(d.hi.abs()));
                }
            }
            pick = (0..widths.len())
                .max_by(|&a, &b| widths[a].total_cmp(&widths[b]))
                .unwrap();
        }
        let same = options[pick][0].0 == options[pick][1].0 && options[pick][0].1 == options[pick][1].1;
        for (c, (blk, d)) in options[pick].iter().enumerate() {
            if same && c == 1 {
                break;
            }
            let (lv, k) = p.lower(top.leg, *blk, d);
            if lv > lower {
                (lower, at) = (lv, (k, top.leg));
            }
            let u = scored[pick][c];
            if u > lower {
                heap.push(Cell {
                    upper: u,
                    leg: top.leg,
                    block: *blk,
                    dims: *d,
                    depth: top.depth + 1,
                });
            }
        }
    };
    Certified {
        upper,
        lower,
        sampled: sampled.eta_min,
        step: at.0,
        leg: at.1,
        cells,
        converged,
    }
}
