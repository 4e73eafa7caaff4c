//! Every file in `shaders/` parses and validates with naga, and every entry point stays within
//! the portable limits: ≤ 256 invocations per workgroup, ≤ 16 KiB of workgroup memory (which
//! wgpu itself does not check at pipeline creation on every backend).

use std::path::PathBuf;

const MAX_INVOCATIONS: u32 = 256;
const MAX_WORKGROUP_BYTES: u32 = 16 * 1024;

#[test]
fn every_shader_validates_within_portable_limits() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("shaders/ exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "wgsl"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 4,
        "expected the kernel families in {}, found {files:?}",
        dir.display()
    );
    for path in files {
        let src = std::fs::read_to_string(&path).expect("readable shader");
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
        assert!(
            !module.entry_points.is_empty(),
            "{}: no entry point",
            path.display()
        );
        let layouter = {
            let mut l = naga::proc::Layouter::default();
            l.update(module.to_ctx()).expect("layout");
            l
        };
        for ep in &module.entry_points {
            let [x, y, z] = ep.workgroup_size;
            let n = x * y * z;
            assert!(
                n <= MAX_INVOCATIONS,
                "{} {}: workgroup of {n} invocations > {MAX_INVOCATIONS}",
                path.display(),
                ep.name
            );
            // Workgroup memory an entry point can reach: all workgroup globals it uses.
            let info = naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::default(),
            )
            .validate(&module)
            .expect("validated above");
            let ep_index = module
                .entry_points
                .iter()
                .position(|e| e.name == ep.name)
                .expect("entry");
            let ep_info = info.get_entry_point(ep_index);
            let bytes: u32 = module
                .global_variables
                .iter()
                .filter(|(h, g)| {
                    g.space == naga::AddressSpace::WorkGroup && !ep_info[*h].is_empty()
                })
                .map(|(_, g)| layouter[g.ty].size)
                .sum();
            assert!(
                bytes <= MAX_WORKGROUP_BYTES,
                "{} {}: {bytes} bytes of workgroup memory > {MAX_WORKGROUP_BYTES}",
                path.display(),
                ep.name
            );
        }
    }
}
