//! Nearest-medoid assignment of every point, CLARA's scoring step, in about `O(n)` per medoid
//! set instead of `O(n k)`: a kd-tree over the points is built once per CLARA run, and each
//! trial's medoids are pushed down it with the filtering algorithm of Kanungo et al. ("An
//! efficient k-means clustering algorithm: analysis and implementation", 2002): a medoid that
//! is farther than another from every point of a cell's bounding box is dropped for the whole
//! cell, and a cell left with one medoid is assigned wholesale.
//!
//! Owns: the tree and the traversal. Must not: change the answer. The labels and distances are
//! exactly those of a brute-force scan (the smallest computed squared distance, ties to the
//! lower centre index): a medoid is only dropped when it is farther by a margin far above
//! rounding error, and every surviving tie is settled by the same comparison as brute force.

use crate::core::matrix::{Rows, sq_dist};

/// Points per leaf; below this, scanning the surviving medoids beats splitting further.
const LEAF_SIZE: usize = 64;

/// Relative margin of the pruning test, far above the rounding error of squared distances
/// (`~(dims + 3) * 2^-53` relative) and far below any difference that matters.
const PRUNE_MARGIN: f64 = 1e-10;

#[derive(Debug, Clone)]
struct Node {
    /// Tree positions `start..end` of the node's points.
    start: usize,
    end: usize,
    /// Child node indices; `None` for a leaf.
    children: Option<(usize, usize)>,
}

/// A kd-tree over a fixed set of points `(n, dims)`, median split on the widest side.
#[derive(Debug, Clone)]
pub(super) struct PointTree {
    dims: usize,
    /// `(n, dims)`: the points in tree order, so a cell's points are contiguous.
    coords: Vec<f64>,
    /// `order[pos]`: the original index of the point at tree position `pos`.
    order: Vec<usize>,
    nodes: Vec<Node>,
    /// `(n_nodes, 2 * dims)`: each node's bounding box, lower corner then upper corner.
    boxes: Vec<f64>,
    depth: usize,
}

impl PointTree {
    /// Builds the tree; the points must be finite (CLARA checks them first).
    pub(super) fn new(points: &Rows) -> Self {
        let dims = points.cols();
        let mut tree = PointTree {
            dims,
            coords: Vec::new(),
            order: (0..points.rows()).collect(),
            nodes: Vec::new(),
            boxes: Vec::new(),
            depth: 0,
        };
        if points.rows() > 0 {
            tree.split(points, 0, points.rows(), 1);
        }
        let mut coords = Vec::with_capacity(points.rows() * dims);
        for &i in &tree.order {
            coords.extend_from_slice(points.row(i));
        }
        tree.coords = coords;
        tree
    }

    /// Builds the node for tree positions `start..end` (non-empty) and returns its index.
    fn split(&mut self, points: &Rows, start: usize, end: usize, depth: usize) -> usize {
        self.depth = self.depth.max(depth);
        let dims = self.dims;
        let mut lo = vec![f64::INFINITY; dims];
        let mut hi = vec![f64::NEG_INFINITY; dims];
        for &i in &self.order[start..end] {
            for (j, &v) in points.row(i).iter().enumerate() {
                lo[j] = lo[j].min(v);
                hi[j] = hi[j].max(v);
            }
        }
        let id = self.nodes.len();
        self.nodes.push(Node {
            start,
            end,
            children: None,
        });
        self.boxes.extend_from_slice(&lo);
        self.boxes.extend_from_slice(&hi);

        let widest = (0..dims)
            .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])).then(b.cmp(&a)))
            .unwrap_or(0);
        if end - start <= LEAF_SIZE || hi[widest] <= lo[widest] {
            return id;
        }
        let mid = start + (end - start) / 2;
        // Ties in the coordinate go by point index, so the tree is a function of the points.
        self.order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
            points.row(a)[widest]
                .total_cmp(&points.row(b)[widest])
                .then(a.cmp(&b))
        });
        let left = self.split(points, start, mid, depth + 1);
        let right = self.split(points, mid, end, depth + 1);
        self.nodes[id].children = Some((left, right));
        id
    }

    fn point(&self, pos: usize) -> &[f64] {
        &self.coords[pos * self.dims..(pos + 1) * self.dims]
    }

    /// For every point (original order): `labels[i]` the nearest row of `centres` `(k, dims)`
    /// and `dist[i]` the Euclidean distance to it. `centres` must be non-empty.
    pub(super) fn assign(&self, centres: &Rows, labels: &mut [usize], dist: &mut [f64]) {
        if self.nodes.is_empty() || centres.is_empty() {
            return;
        }
        let all: Vec<usize> = (0..centres.rows()).collect();
        // One candidate buffer per depth, reused across the whole traversal.
        let mut pool = vec![Vec::with_capacity(all.len()); self.depth + 1];
        let mut t = Traversal {
            tree: self,
            centres,
            pool: &mut pool,
            labels,
            dist,
        };
        // A dimension known at compile time lets the distance loop unroll; the embedding has 5.
        match self.dims {
            1 => t.visit::<1>(0, &all, 0),
            2 => t.visit::<2>(0, &all, 0),
            3 => t.visit::<3>(0, &all, 0),
            4 => t.visit::<4>(0, &all, 0),
            5 => t.visit::<5>(0, &all, 0),
            6 => t.visit::<6>(0, &all, 0),
            7 => t.visit::<7>(0, &all, 0),
            8 => t.visit::<8>(0, &all, 0),
            _ => t.visit::<0>(0, &all, 0),
        }
    }
}

/// Squared distance, with the dimension fixed at compile time when `D > 0`
/// (so the inlined [`sq_dist`] is fully unrolled). It is `sq_dist` itself,
/// so the value is bit-for-bit the same.
#[inline(always)]
fn sqd<const D: usize>(a: &[f64], b: &[f64]) -> f64 {
    if D > 0
        && let (Ok(a), Ok(b)) = (<&[f64; D]>::try_from(a), <&[f64; D]>::try_from(b))
    {
        return sq_dist(a, b);
    }
    sq_dist(a, b)
}

/// The state of one assignment pass down the tree.
struct Traversal<'a> {
    tree: &'a PointTree,
    centres: &'a Rows,
    pool: &'a mut [Vec<usize>],
    labels: &'a mut [usize],
    dist: &'a mut [f64],
}

impl Traversal<'_> {
    fn visit<const D: usize>(&mut self, node: usize, candidates: &[usize], depth: usize) {
        let tree = self.tree;
        let centres = self.centres;
        let dims = tree.dims;
        let Node {
            start,
            end,
            children,
        } = tree.nodes[node].clone();
        let bbox = &tree.boxes[node * 2 * dims..(node + 1) * 2 * dims];
        let (lo, hi) = bbox.split_at(dims);

        let mut kept = std::mem::take(&mut self.pool[depth]);
        kept.clear();
        if candidates.len() == 1 {
            kept.extend_from_slice(candidates);
        } else {
            // The candidate nearest the cell's middle is the one the others are tested against.
            let mut mid = [0.0; 8];
            let mid = if dims <= 8 {
                &mut mid[..dims]
            } else {
                &mut vec![0.0; dims][..]
            };
            for (m, (l, h)) in mid.iter_mut().zip(lo.iter().zip(hi)) {
                *m = 0.5 * (l + h);
            }
            let mut zstar = candidates[0];
            let mut best = f64::INFINITY;
            for &z in candidates {
                let d = sqd::<D>(mid, centres.row(z));
                if d < best {
                    best = d;
                    zstar = z;
                }
            }
            let diag = sqd::<D>(lo, hi);
            let cs = centres.row(zstar);
            for &z in candidates {
                if z != zstar && dominated::<D>(lo, hi, centres.row(z), cs, diag) {
                    continue;
                }
                kept.push(z);
            }
        }

        if kept.len() == 1 {
            let c = kept[0];
            let centre = centres.row(c);
            for pos in start..end {
                let i = tree.order[pos];
                self.labels[i] = c;
                self.dist[i] = sqd::<D>(tree.point(pos), centre).sqrt();
            }
        } else if let Some((left, right)) = children {
            self.visit::<D>(left, &kept, depth + 1);
            self.visit::<D>(right, &kept, depth + 1);
        } else {
            for pos in start..end {
                let p = tree.point(pos);
                // `kept` is in ascending centre order, so strict `<` sends ties to the lower.
                let mut best = kept[0];
                let mut best_d = f64::INFINITY;
                for &c in &kept {
                    let d = sqd::<D>(p, centres.row(c));
                    if d < best_d {
                        best_d = d;
                        best = c;
                    }
                }
                let i = tree.order[pos];
                self.labels[i] = best;
                self.dist[i] = best_d.sqrt();
            }
        }
        self.pool[depth] = kept;
    }
}

/// Whether centre `z` is farther than `zs` from every point of the box `[lo, hi]`. The
/// difference of squared distances is linear in the point, so its minimum over the box is at
/// the corner furthest in the direction `z - zs`; the margin scales with the largest squared
/// distance any point of the box can have (`<= 2 (|v - z|^2 + diag)`), which bounds the
/// rounding of both sides.
#[inline(always)]
fn dominated<const D: usize>(lo: &[f64], hi: &[f64], z: &[f64], zs: &[f64], diag: f64) -> bool {
    let n = if D > 0 { D } else { lo.len() };
    let mut dz = 0.0;
    let mut dzs = 0.0;
    for j in 0..n {
        let v = if z[j] > zs[j] { hi[j] } else { lo[j] };
        dz += (v - z[j]) * (v - z[j]);
        dzs += (v - zs[j]) * (v - zs[j]);
    }
    dz - dzs > PRUNE_MARGIN * (2.0 * dz + 2.0 * dzs + 4.0 * diag)
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn brute(points: &Rows, centres: &Rows) -> (Vec<usize>, Vec<f64>) {
        points
            .iter()
            .map(|p| {
                let mut best = 0;
                let mut best_d = f64::INFINITY;
                for (c, centre) in centres.iter().enumerate() {
                    let d = sq_dist(p, centre);
                    if d < best_d {
                        best_d = d;
                        best = c;
                    }
                }
                (best, best_d.sqrt())
            })
            .unzip()
    }

    #[test]
    fn tree_assignment_equals_brute_force_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (n, dims, k) in [
            (1, 1, 1),
            (5, 2, 3),
            (1000, 5, 10),
            (3000, 5, 100),
            (500, 12, 7),
        ] {
            let points =
                Rows::new((0..n * dims).map(|_| rng.r#gen::<f64>()).collect(), dims).unwrap();
            let idx: Vec<usize> = (0..k).map(|_| rng.gen_range(0..n)).collect();
            let centres = points.select(&idx);
            let tree = PointTree::new(&points);
            let mut labels = vec![usize::MAX; n];
            let mut dist = vec![f64::NAN; n];
            tree.assign(&centres, &mut labels, &mut dist);
            let (bl, bd) = brute(&points, &centres);
            assert_eq!(labels, bl, "n={n} dims={dims} k={k}");
            assert_eq!(dist, bd, "n={n} dims={dims} k={k}");
        }
    }

    #[test]
    fn duplicate_points_and_tied_centres_go_to_the_lower_centre_as_in_brute_force() {
        // A coarse integer grid with many identical points and identical centres.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 2000;
        let points = Rows::new(
            (0..n * 3)
                .map(|_| f64::from(rng.gen_range(0u8..4)))
                .collect(),
            3,
        )
        .unwrap();
        let centres = points.select(&[0, 0, 5, 17, 17, 40, 41, 99]);
        let tree = PointTree::new(&points);
        let mut labels = vec![0; n];
        let mut dist = vec![0.0; n];
        tree.assign(&centres, &mut labels, &mut dist);
        let (bl, bd) = brute(&points, &centres);
        assert_eq!(labels, bl);
        assert_eq!(dist, bd);
    }
}
