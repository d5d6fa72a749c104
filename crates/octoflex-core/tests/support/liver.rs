// The liver surface for tests, profiles and examples (the core itself has no IO): the
// repository's `data/liver-smooth.obj` (SOFA's, LGPL-2.1: `data/PROVENANCE.md`; centimetres,
// scaled to metres), or the file named by `OCTOFLEX_LIVER`. A missing file panics with its
// path, so a check that needs the liver fails rather than passing without it. Included with
// `#[path]` or `include!` where needed.

/// Minimal OBJ reader (v / f lines, polygon fans), vertices scaled by `scale`; panics when
/// the file cannot be read.
pub fn read_obj(path: &str, scale: f64) -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| {
        panic!("cannot read the liver surface {path}: {e} (it is data/liver-smooth.obj of the repository; restore it with `git checkout -- data`, or set OCTOFLEX_LIVER to a copy)")
    });
    let (mut v, mut f) = (Vec::new(), Vec::new());
    for line in text.lines() {
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let p: Vec<f64> = it.take(3).map(|s| s.parse().unwrap()).collect();
                v.push([p[0] * scale, p[1] * scale, p[2] * scale]);
            }
            Some("f") => {
                let idx: Vec<i64> = it.map(|s| s.split('/').next().unwrap().parse::<i64>().unwrap() - 1).collect();
                for k in 1..idx.len() - 1 {
                    f.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
            _ => {}
        }
    }
    (v, f)
}

/// Path of the liver surface: `OCTOFLEX_LIVER`, else the repository's `data/` folder.
pub fn liver_path() -> String {
    std::env::var("OCTOFLEX_LIVER").unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../data/liver-smooth.obj").to_string())
}

/// The liver surface in metres; panics when the file is missing.
#[allow(dead_code)]
pub fn liver_surface() -> (Vec<[f64; 3]>, Vec<[i64; 3]>) {
    read_obj(&liver_path(), 0.01)
}
