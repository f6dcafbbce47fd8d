//! f32 linear layer over the blocked weight layout (see `image::layout`).

use crate::image::layout::F32_ROW_BLOCK;

const B: usize = F32_ROW_BLOCK;

/// One f32 linear layer, borrowed from the image.
#[derive(Debug, Clone, Copy)]
pub struct DenseF32<'a> {
    /// Output rows.
    pub out_dim: usize,
    /// Inputs per row.
    pub in_dim: usize,
    /// `out_dim * in_dim` weights, blocked by 8 rows.
    pub weight: &'a [f32],
    /// `out_dim` biases.
    pub bias: &'a [f32],
}

impl DenseF32<'_> {
    /// `y = W x + b`, optionally followed by ReLU.
    /// `x` has `in_dim` values and `y` has `out_dim`; the model guarantees both.
    pub fn forward(&self, x: &[f32], y: &mut [f32], relu: bool) {
        // An AVX2 build of this loop was measured no faster (the paper-size
        // pass is bound by reading its 5.25 MB of weights), so there is none.
        let n = self.in_dim;
        let x = &x[..n];
        let full_blocks = self.out_dim / B;
        let mut block = 0;
        // Two full blocks at a time: four independent vector chains on the host.
        while block + 2 <= full_blocks {
            let row = block * B;
            let (wa, wb) = self.weight[row * n..(row + 2 * B) * n].split_at(B * n);
            let (acc_a, acc_b) = dot_block_pair(wa, wb, x);
            finish(&acc_a, &self.bias[row..row + B], &mut y[row..row + B], relu);
            finish(&acc_b, &self.bias[row + B..row + 2 * B], &mut y[row + B..row + 2 * B], relu);
            block += 2;
        }
        if block < full_blocks {
            let row = block * B;
            let acc = dot_block(&self.weight[row * n..(row + B) * n], x);
            finish(&acc, &self.bias[row..row + B], &mut y[row..row + B], relu);
        }
        let row = full_blocks * B;
        let width = self.out_dim - row;
        if width > 0 {
            let mut acc = [0.0f32; B];
            let w = &self.weight[row * n..(row + width) * n];
            for (wj, &xj) in w.chunks_exact(width).zip(x) {
                for (a, &wr) in acc.iter_mut().zip(wj) {
                    *a = *a + wr * xj;
                }
            }
            finish(&acc[..width], &self.bias[row..], &mut y[row..self.out_dim], relu);
        }
    }
}

#[inline(always)]
fn dot_block(w: &[f32], x: &[f32]) -> [f32; B] {
    let mut acc = [0.0f32; B];
    let (cols, _) = w.as_chunks::<B>();
    for (wj, &xj) in cols.iter().zip(x) {
        for r in 0..B {
            acc[r] = acc[r] + wj[r] * xj;
        }
    }
    acc
}

#[inline(always)]
fn dot_block_pair(wa: &[f32], wb: &[f32], x: &[f32]) -> ([f32; B], [f32; B]) {
    let (mut acc_a, mut acc_b) = ([0.0f32; B], [0.0f32; B]);
    let (cols_a, _) = wa.as_chunks::<B>();
    let (cols_b, _) = wb.as_chunks::<B>();
    for ((ja, jb), &xj) in cols_a.iter().zip(cols_b).zip(x) {
        for r in 0..B {
            acc_a[r] = acc_a[r] + ja[r] * xj;
            acc_b[r] = acc_b[r] + jb[r] * xj;
        }
    }
    (acc_a, acc_b)
}

#[inline(always)]
fn finish(acc: &[f32], bias: &[f32], y: &mut [f32], relu: bool) {
    for ((out, &a), &b) in y.iter_mut().zip(acc).zip(bias) {
        let v = a + b;
        // A NaN passes through, so the caller's finiteness check reports it.
        *out = if relu && v <= 0.0 { 0.0 } else { v };
    }
}
