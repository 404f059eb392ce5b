//! TSPLIB's explicit weight layouts, unpacked into a full matrix.

/// An `EDGE_WEIGHT_FORMAT` of TSPLIB. The triangular ones describe a
/// symmetric matrix; a `_COL` layout lists the same numbers as the `_ROW`
/// layout of the other triangle, so each maps to one of the row layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightFormat {
    FullMatrix,
    UpperRow,
    LowerRow,
    UpperDiagRow,
    LowerDiagRow,
}

impl WeightFormat {
    /// Every name TSPLIB defines for an explicit matrix.
    pub const NAMES: &'static str = "FULL_MATRIX, UPPER_ROW, LOWER_ROW, UPPER_DIAG_ROW, LOWER_DIAG_ROW, \
         UPPER_COL, LOWER_COL, UPPER_DIAG_COL, LOWER_DIAG_COL";

    pub fn parse(name: &str) -> Option<WeightFormat> {
        Some(match name {
            "FULL_MATRIX" => WeightFormat::FullMatrix,
            "UPPER_ROW" | "LOWER_COL" => WeightFormat::UpperRow,
            "LOWER_ROW" | "UPPER_COL" => WeightFormat::LowerRow,
            "UPPER_DIAG_ROW" | "LOWER_DIAG_COL" => WeightFormat::UpperDiagRow,
            "LOWER_DIAG_ROW" | "UPPER_DIAG_COL" => WeightFormat::LowerDiagRow,
            _ => return None,
        })
    }

    /// The columns row `i` of a `dim`-node matrix lists, in order.
    fn row(self, i: usize, dim: usize) -> std::ops::Range<usize> {
        match self {
            WeightFormat::FullMatrix => 0..dim,
            WeightFormat::UpperRow => i + 1..dim,
            WeightFormat::LowerRow => 0..i,
            WeightFormat::UpperDiagRow => i..dim,
            WeightFormat::LowerDiagRow => 0..i + 1,
        }
    }

    /// How many numbers the section holds for `dim` nodes.
    pub fn count(self, dim: usize) -> usize {
        (0..dim).map(|i| self.row(i, dim).len()).sum()
    }

    /// The full [dim, dim] matrix, row-major, from the section's numbers in
    /// file order (exactly [`WeightFormat::count`] of them). A triangle is
    /// mirrored; an absent diagonal is 0.
    pub fn unpack(self, dim: usize, values: &[f64]) -> Vec<f64> {
        debug_assert_eq!(values.len(), self.count(dim));
        let mut m = vec![0.0; dim * dim];
        let mut next = values.iter().copied();
        for i in 0..dim {
            for j in self.row(i, dim) {
                let v = next.next().unwrap_or(0.0);
                m[i * dim + j] = v;
                if self != WeightFormat::FullMatrix {
                    m[j * dim + i] = v;
                }
            }
        }
        m
    }

    /// What to tell a user whose section has the wrong shape: `lines` holds
    /// the count of numbers on each line of the section, with its line number.
    pub fn shape_error(self, name: &str, dim: usize, lines: &[(usize, usize)]) -> (usize, String) {
        let got: usize = lines.iter().map(|l| l.1).sum();
        let need = self.count(dim);
        let first_line = lines.first().map_or(0, |l| l.0);
        // One row per line is how every library writes these; name the first
        // line that breaks that layout when the totals disagree.
        for (i, &(ln, count)) in lines.iter().enumerate().take(dim) {
            let want = self.row(i, dim).len();
            if count != want {
                return (
                    ln,
                    format!(
                        "row {} has {count} weights where {name} with DIMENSION {dim} needs {want} \
                         (the section holds {got} weights in {} rows, it needs {need} in {dim} rows)",
                        i + 1,
                        lines.len()
                    ),
                );
            }
        }
        (
            lines.get(dim).map_or(first_line, |l| l.0),
            format!(
                "{} rows hold {got} weights where {name} with DIMENSION {dim} needs {dim} rows, {need} weights",
                lines.len()
            ),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 4-node symmetric matrix [[0,1,2,3],[1,0,4,5],[2,4,0,6],[3,5,6,0]]
    /// in every layout TSPLIB defines.
    #[test]
    fn every_layout_unpacks_to_the_same_matrix() {
        let full = [0., 1., 2., 3., 1., 0., 4., 5., 2., 4., 0., 6., 3., 5., 6., 0.];
        let cases: [(&str, &[f64]); 9] = [
            ("FULL_MATRIX", &full),
            ("UPPER_ROW", &[1., 2., 3., 4., 5., 6.]),
            ("LOWER_COL", &[1., 2., 3., 4., 5., 6.]),
            ("LOWER_ROW", &[1., 2., 4., 3., 5., 6.]),
            ("UPPER_COL", &[1., 2., 4., 3., 5., 6.]),
            ("UPPER_DIAG_ROW", &[0., 1., 2., 3., 0., 4., 5., 0., 6., 0.]),
            ("LOWER_DIAG_COL", &[0., 1., 2., 3., 0., 4., 5., 0., 6., 0.]),
            ("LOWER_DIAG_ROW", &[0., 1., 0., 2., 4., 0., 3., 5., 6., 0.]),
            ("UPPER_DIAG_COL", &[0., 1., 0., 2., 4., 0., 3., 5., 6., 0.]),
        ];
        for (name, values) in cases {
            let f = WeightFormat::parse(name).unwrap();
            assert_eq!(f.count(4), values.len(), "{name}");
            assert_eq!(f.unpack(4, values), full, "{name}");
        }
        assert_eq!(WeightFormat::parse("FUNCTION"), None);
    }

    #[test]
    fn a_short_row_is_named_by_its_line() {
        let f = WeightFormat::LowerDiagRow;
        let (line, msg) = f.shape_error("LOWER_DIAG_ROW", 3, &[(10, 1), (11, 2), (12, 2)]);
        assert_eq!(line, 12);
        assert!(msg.contains("row 3 has 2 weights") && msg.contains("needs 3"), "{msg}");
        let (line, msg) = f.shape_error("LOWER_DIAG_ROW", 2, &[(10, 1), (11, 2), (12, 3)]);
        assert_eq!(line, 12);
        assert!(
            msg.contains("3 rows hold 6 weights") && msg.contains("needs 2 rows"),
            "{msg}"
        );
    }
}
