//! Continuous Lyapunov equation `A^T P + P A = -Q` (note section 5: the P of the RBF weight law).
//!
//! Solved by vectorisation: with column-major `vec`, `vec(A^T P + P A) = (I (x) A^T + A^T (x) I)
//! vec(P)`, an `n^2 x n^2` linear system solved by LU with partial pivoting. That is exact and
//! cheap for the 4x4 error system of the arm (a 16x16 solve, done once).

use nalgebra::{DMatrix, DVector, SMatrix};

/// Why the Lyapunov equation has no (unique) solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LyapunovError {
    /// `A` has eigenvalues `l_i + l_j = 0`, so the Kronecker system is singular.
    Singular,
}

/// Solves `A^T P + P A = -Q` for `P`. For a Hurwitz `A` and a symmetric positive definite `Q`
/// the solution is symmetric positive definite; the result is symmetrised to remove round-off.
pub fn solve_continuous_lyapunov<const N: usize>(
    a: &SMatrix<f64, N, N>,
    q: &SMatrix<f64, N, N>,
) -> Result<SMatrix<f64, N, N>, LyapunovError> {
    let n2 = N * N;
    let at = a.transpose();
    // Row/column index of vec(P): k = col * N + row.
    let mut k = DMatrix::<f64>::zeros(n2, n2);
    for col in 0..N {
        for row in 0..N {
            let r = col * N + row;
            // (A^T P)[row, col] = sum_m A^T[row, m] P[m, col]
            for m in 0..N {
                k[(r, col * N + m)] += at[(row, m)];
            }
            // (P A)[row, col] = sum_m P[row, m] A[m, col]
            for m in 0..N {
                k[(r, m * N + row)] += a[(m, col)];
            }
        }
    }
    let rhs = DVector::<f64>::from_iterator(n2, q.iter().map(|v| -v));
    let x = k.lu().solve(&rhs).ok_or(LyapunovError::Singular)?;
    let p = SMatrix::<f64, N, N>::from_iterator(x.iter().copied());
    Ok((p + p.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Matrix4};

    /// For the scalar-block system `A = [0 1; -kp -kv]`, `Q = q I` the closed form is
    /// `p12 = q/(2 kp)`, `p22 = (q + 2 p12)/(2 kv)`, `p11 = kp p22 + kv p12`.
    #[test]
    fn matches_closed_form_of_second_order_error_system() {
        let (kp, kv, qv) = (9.0, 6.0, 50.0);
        let a = Matrix2::new(0.0, 1.0, -kp, -kv);
        let p = solve_continuous_lyapunov(&a, &(Matrix2::identity() * qv)).unwrap();
        let p12 = qv / (2.0 * kp);
        let p22 = (qv + 2.0 * p12) / (2.0 * kv);
        let p11 = kp * p22 + kv * p12;
        let expected = Matrix2::new(p11, p12, p12, p22);
        assert!((p - expected).norm() < 1e-10, "{p} vs {expected}");
    }

    /// A non-symmetric, non-block Hurwitz A: the residual vanishes and P is SPD.
    #[test]
    fn residual_vanishes_for_general_hurwitz_matrix() {
        let a = Matrix4::new(
            -1.0, 2.0, 0.0, 0.5, //
            -2.0, -1.5, 1.0, 0.0, //
            0.0, 0.3, -3.0, 1.0, //
            0.2, 0.0, -1.0, -0.7,
        );
        assert!(a.complex_eigenvalues().iter().all(|l| l.re < 0.0));
        let q = Matrix4::from_diagonal(&nalgebra::Vector4::new(1.0, 2.0, 3.0, 4.0));
        let p = solve_continuous_lyapunov(&a, &q).unwrap();
        let residual = a.transpose() * p + p * a + q;
        assert!(residual.norm() < 1e-10, "{residual}");
        assert!(p.symmetric_eigenvalues().min() > 0.0);
    }

    #[test]
    fn singular_when_eigenvalues_sum_to_zero() {
        let a = Matrix2::new(1.0, 0.0, 0.0, -1.0);
        assert_eq!(
            solve_continuous_lyapunov(&a, &Matrix2::identity()),
            Err(LyapunovError::Singular)
        );
    }
}
