//! The eight symmetries of the unit square, and instances mapped by them.
//!
//! A tour's cost is the same in every image of its instance, which is what
//! POMO's x8 augmentation and a symmetric baseline rely on; the generators
//! draw coordinates in the unit square so that every image lies in it too.

use crate::instance::Instance;

/// The i-th of the eight symmetries of the unit square (i in 0..8); 0 is the identity.
pub fn symmetry(i: usize, [x, y]: [f32; 2]) -> [f32; 2] {
    match i {
        0 => [x, y],
        1 => [y, x],
        2 => [1.0 - x, y],
        3 => [y, 1.0 - x],
        4 => [x, 1.0 - y],
        5 => [1.0 - y, x],
        6 => [1.0 - x, 1.0 - y],
        _ => [1.0 - y, 1.0 - x],
    }
}

/// Each instance followed by its images under the first `symmetries` of the
/// unit square's eight symmetries (the first is the identity): the groups of
/// a run that trains with a symmetric baseline. Named `NAME~s` for s > 0.
pub fn symmetric_copies(instances: Vec<Instance>, symmetries: usize) -> Vec<Instance> {
    if symmetries <= 1 {
        return instances;
    }
    let mut out = Vec::with_capacity(instances.len() * symmetries);
    for inst in instances {
        let copies: Vec<_> = (1..symmetries)
            .map(|s| {
                let coords = inst.coords().iter().map(|&p| symmetry(s, p)).collect();
                inst.with_coords_of(format!("{}~{s}", inst.name), coords)
            })
            .collect();
        out.push(inst);
        out.extend(copies);
    }
    out
}
