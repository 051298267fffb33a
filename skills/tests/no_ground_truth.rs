//! Skills see only what a real driver gives: the simulator's ground truth is
//! for the run report's metrics alone. This test reads the skills' sources
//! and fails on any use of the truth interface or the simulator backend.

#[test]
fn skills_never_touch_ground_truth_or_the_simulator() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let forbidden =
        ["GroundTruth", "sonotree_drivers::sim", "sim::", "downcast", "_true(", "vessel_sections", "as_any"];
    let mut checked = 0;
    let mut stack = vec![dir];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).expect("skills/src") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let text = std::fs::read_to_string(&path).expect("source");
            for (n, line) in text.lines().enumerate() {
                for f in forbidden {
                    assert!(!line.contains(f), "{}:{}: skills must not use `{f}`: {line}", path.display(), n + 1);
                }
            }
            checked += 1;
        }
    }
    assert!(checked >= 3, "the skill sources were found");
}
