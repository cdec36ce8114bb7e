//! Exact Euclidean distance transform of a binary grid (Felzenszwalb & Huttenlocher, 2012):
//! for every cell, the distance between its centre and the nearest blocked cell's centre.

/// Squared distances, in cells², from each cell centre to the nearest `blocked` cell centre
/// (`f32::INFINITY` when nothing is blocked).
pub fn squared_distance_transform(blocked: &[bool], width: usize, height: usize) -> Vec<f32> {
    let inf = f32::INFINITY;
    let mut grid: Vec<f32> = blocked.iter().map(|&b| if b { 0.0 } else { inf }).collect();
    let mut scratch = Scratch::new(width.max(height));
    // Columns, then rows: the 2-D transform separates into 1-D ones.
    let mut column = vec![0.0f32; height];
    for x in 0..width {
        for y in 0..height {
            column[y] = grid[y * width + x];
        }
        scratch.transform(&column);
        for y in 0..height {
            grid[y * width + x] = scratch.out[y];
        }
    }
    for y in 0..height {
        let row = &mut grid[y * width..(y + 1) * width];
        scratch.transform(row);
        row.copy_from_slice(&scratch.out[..width]);
    }
    grid
}

/// Buffers of the 1-D lower-envelope-of-parabolas pass.
struct Scratch {
    v: Vec<usize>,
    z: Vec<f32>,
    out: Vec<f32>,
}

impl Scratch {
    fn new(n: usize) -> Self {
        Self { v: vec![0; n], z: vec![0.0; n + 1], out: vec![0.0; n] }
    }

    /// `out[q] = min_p (f[p] + (q − p)²)`.
    fn transform(&mut self, f: &[f32]) {
        let n = f.len();
        let Some(first) = f.iter().position(|x| x.is_finite()) else {
            self.out[..n].fill(f32::INFINITY);
            return;
        };
        let (v, z) = (&mut self.v, &mut self.z);
        let mut k = 0usize;
        v[0] = first;
        z[0] = f32::NEG_INFINITY;
        z[1] = f32::INFINITY;
        for q in first + 1..n {
            if !f[q].is_finite() {
                continue;
            }
            loop {
                let p = v[k];
                let s = ((f[q] + (q * q) as f32) - (f[p] + (p * p) as f32)) / (2.0 * (q as f32 - p as f32));
                if s <= z[k] && k > 0 {
                    k -= 1;
                } else {
                    k += 1;
                    v[k] = q;
                    z[k] = s;
                    z[k + 1] = f32::INFINITY;
                    break;
                }
            }
        }
        let mut k = 0usize;
        for q in 0..n {
            while z[k + 1] < q as f32 {
                k += 1;
            }
            let p = v[k];
            let d = q as f32 - p as f32;
            self.out[q] = d * d + f[p];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_brute_force() {
        let (w, h) = (13, 9);
        let blocked: Vec<bool> = (0..w * h).map(|i| (i * 7919) % 23 == 0).collect();
        let d = squared_distance_transform(&blocked, w, h);
        for y in 0..h {
            for x in 0..w {
                let mut best = f32::INFINITY;
                for by in 0..h {
                    for bx in 0..w {
                        if blocked[by * w + bx] {
                            let (dx, dy) = (x as f32 - bx as f32, y as f32 - by as f32);
                            best = best.min(dx * dx + dy * dy);
                        }
                    }
                }
                assert_eq!(d[y * w + x], best, "cell {x},{y}");
            }
        }
    }

    #[test]
    fn nothing_blocked_is_infinite() {
        assert!(squared_distance_transform(&[false; 6], 3, 2).iter().all(|d| d.is_infinite()));
    }
}
