//! Contour tracing (section II.A.1): the binary edge map E into ordered point chains
//! P = {p_1, ..., p_n}.
//!
//! Takes a one-pixel-wide 8-connected edge map (as [`super::canny`] gives it), gives chains of
//! pixel centres `[x, y]` (x = column, y = row). Pixels are classified by their number of
//! 8-neighbours: 1 = end point, 2 = chain pixel, 3 or more = junction. Adjacent junction pixels
//! form one junction cluster, represented by its centroid; every chain that reaches a cluster
//! ends at that centroid, so the branches of a junction meet at one point. Chains run from end
//! point or junction to end point or junction; the chain pixels left over form loops, returned
//! with their first point repeated at the end. Isolated pixels give no chain.

use ndarray::Array2;

/// 8-neighbour offsets (dx, dy).
const NBR: [(isize, isize); 8] = [
    (0, -1),
    (1, -1),
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
];

/// Traces an edge map (nonzero = edge) into ordered chains of pixel centres.
///
/// The map is first thinned to a one-pixel-wide skeleton (the same topology-preserving pass
/// [`super::canny`] ends with; a Canny map is unchanged by it), so staircase corners do not
/// read as junctions. Open chains start and end at end points or junction centroids; closed
/// loops repeat their first point at the end (so `first == last` marks a closed chain).
/// Deterministic: chains are found in raster order.
pub fn trace_contours(edges: &Array2<u8>) -> Vec<Vec<[f32; 2]>> {
    let (h, w) = edges.dim();
    let mut map: Vec<u8> = edges.iter().map(|&v| (v != 0) as u8).collect();
    super::canny::thin(&mut map, w, h);
    trace_slice(&map, w, h)
}

pub(crate) fn trace_slice(map: &[u8], w: usize, h: usize) -> Vec<Vec<[f32; 2]>> {
    let n = w * h;
    if n == 0 {
        return Vec::new();
    }
    // Ring code (bit k = neighbour k of NBR is an edge pixel) and degree of every edge pixel.
    let pixels: Vec<usize> = (0..n).filter(|&i| map[i] != 0).collect();
    let mut code = vec![0u8; n];
    let mut degree = vec![0u8; n];
    for &i in &pixels {
        let c = super::canny::ring_code_at(map, w, h, i);
        code[i] = c;
        degree[i] = c.count_ones() as u8;
    }
    let offs: [isize; 8] = NBR.map(|(dx, dy)| dy * w as isize + dx);
    let nbrs = |i: usize| -> ([usize; 8], usize) {
        let mut out = [0usize; 8];
        let mut c = 0;
        let mut bits = code[i];
        while bits != 0 {
            let k = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            out[c] = (i as isize + offs[k]) as usize;
            c += 1;
        }
        (out, c)
    };
    // Junction clusters: label 8-connected groups of degree >= 3 pixels, centroid per label.
    const NONE: u32 = u32::MAX;
    let mut cluster = vec![NONE; n];
    let mut centroids: Vec<[f32; 2]> = Vec::new();
    let mut stack = Vec::new();
    for &i in &pixels {
        if degree[i] < 3 || cluster[i] != NONE {
            continue;
        }
        let label = centroids.len() as u32;
        let (mut sx, mut sy, mut cnt) = (0.0f64, 0.0f64, 0usize);
        cluster[i] = label;
        stack.push(i);
        while let Some(p) = stack.pop() {
            sx += (p % w) as f64;
            sy += (p / w) as f64;
            cnt += 1;
            let (nb, c) = nbrs(p);
            for &q in &nb[..c] {
                if degree[q] >= 3 && cluster[q] == NONE {
                    cluster[q] = label;
                    stack.push(q);
                }
            }
        }
        centroids.push([(sx / cnt as f64) as f32, (sy / cnt as f64) as f32]);
    }
    let centre = |i: usize| [(i % w) as f32, (i / w) as f32];
    let mut visited = vec![false; n];
    let mut chains: Vec<Vec<[f32; 2]>> = Vec::new();

    // Walks from `start` (a chain or end pixel next to `from`) along degree-2 pixels until an
    // end point or a junction; returns the pixel indices walked and the terminal junction label.
    let walk = |start: usize, from: usize, visited: &mut [bool]| -> (Vec<usize>, Option<u32>) {
        let mut path = Vec::new();
        let (mut prev, mut cur) = (from, start);
        loop {
            if cluster[cur] != NONE {
                return (path, Some(cluster[cur]));
            }
            path.push(cur);
            visited[cur] = true;
            if degree[cur] != 2 {
                return (path, None);
            }
            let (nb, c) = nbrs(cur);
            let next = nb[..c].iter().copied().find(|&q| q != prev);
            match next {
                Some(q) if !visited[q] || cluster[q] != NONE => {
                    prev = cur;
                    cur = q;
                }
                _ => return (path, None),
            }
        }
    };

    // 1. Chains starting at end points.
    for &i in &pixels {
        if degree[i] != 1 || visited[i] {
            continue;
        }
        visited[i] = true;
        let mut pts = vec![centre(i)];
        let (nb, _) = nbrs(i);
        let (path, end) = if cluster[nb[0]] != NONE {
            (Vec::new(), Some(cluster[nb[0]]))
        } else if visited[nb[0]] {
            (Vec::new(), None)
        } else {
            walk(nb[0], i, &mut visited)
        };
        pts.extend(path.iter().map(|&p| centre(p)));
        if let Some(l) = end {
            pts.push(centroids[l as usize]);
        }
        if pts.len() >= 2 {
            chains.push(pts);
        }
    }
    // 2. Chains starting at junction clusters.
    for &i in &pixels {
        if cluster[i] == NONE {
            continue;
        }
        let label = cluster[i];
        let (nb, c) = nbrs(i);
        for &q in &nb[..c] {
            if cluster[q] != NONE || visited[q] {
                continue;
            }
            let (path, end) = walk(q, i, &mut visited);
            let mut pts = Vec::with_capacity(path.len() + 2);
            pts.push(centroids[label as usize]);
            pts.extend(path.iter().map(|&p| centre(p)));
            if let Some(l) = end {
                pts.push(centroids[l as usize]);
            }
            if pts.len() >= 2 {
                chains.push(pts);
            }
        }
    }
    // 3. Loops of chain pixels not reached from any end point or junction.
    for &i in &pixels {
        if visited[i] || degree[i] != 2 {
            continue;
        }
        let (nb, _) = nbrs(i);
        visited[i] = true;
        let (path, _) = walk(nb[0], i, &mut visited);
        let mut pts = Vec::with_capacity(path.len() + 2);
        pts.push(centre(i));
        pts.extend(path.iter().map(|&p| centre(p)));
        // The walk stops next to `i`; close the loop when it really came round.
        if let Some(&last) = path.last() {
            let (dx, dy) = (
                (last % w) as isize - (i % w) as isize,
                (last / w) as isize - (i / w) as isize,
            );
            if dx.abs() <= 1 && dy.abs() <= 1 && path.len() >= 2 {
                pts.push(centre(i));
            }
        }
        if pts.len() >= 2 {
            chains.push(pts);
        }
    }
    chains
}
