//! Every file in `shaders/` parses and validates with naga as the loader composes it (shared
//! includes pasted in), and every entry point stays within the portable limits: ≤ 256
//! invocations per workgroup, ≤ 16 KiB of workgroup memory (which wgpu itself does not check
//! at pipeline creation on every backend). Every Rust parameter block matches its WGSL struct
//! byte for byte, by naga's layouter.

use std::path::{Path, PathBuf};

use mosaicnav::gpu::shader::{ParamLayout, SHARED, compose};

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
    let mut included = Vec::new();
    for path in files {
        let raw = std::fs::read_to_string(&path).expect("readable shader");
        included.extend(
            SHARED
                .iter()
                .filter(|(n, _)| raw.contains(n))
                .map(|(n, _)| *n),
        );
        let src = compose(&raw)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .into_owned();
        assert!(
            !src.contains("#include"),
            "{}: an include is left after composing",
            path.display()
        );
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
    for (name, _) in SHARED {
        assert!(
            included.contains(name),
            "{name} is embedded but no shader includes it"
        );
    }
}

/// The shipped shader file `name`, composed as the loader composes it.
fn composed_module(name: &str) -> naga::Module {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("shaders")
        .join(name);
    let raw = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
    let src = compose(&raw).unwrap_or_else(|e| panic!("{name}: {e}"));
    naga::front::wgsl::parse_str(&src)
        .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)))
}

/// Every Rust parameter block (uploaded by `params_buffer`, or a per-item table such as
/// correlation's `PointGeom`) against its WGSL struct, by naga's layouter: the same size, and
/// every named member at the same offset on both sides. Members named `_…` are padding and
/// count only through the size. A block mirrored by hand drifts silently (a field added on
/// one side shifts every later one); this is where it would show.
#[test]
fn every_parameter_block_matches_its_wgsl_layout() {
    let layouts: Vec<ParamLayout> = mosaicnav::gpu::shader::param_layouts()
        .into_iter()
        .chain(mosaicnav::sim::param_layouts())
        .collect();
    assert!(
        layouts.len() >= 7,
        "expected the hand-mirrored blocks, found {}",
        layouts.len()
    );
    let mut checked = Vec::new();
    for l in &layouts {
        let what = format!("{} ({}::{})", l.rust_struct, l.shader, l.wgsl_struct);
        let module = composed_module(l.shader);
        let mut layouter = naga::proc::Layouter::default();
        layouter.update(module.to_ctx()).expect("layout");
        let (handle, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(l.wgsl_struct))
            .unwrap_or_else(|| panic!("{what}: no such WGSL struct"));
        let naga::TypeInner::Struct { members, span } = &ty.inner else {
            panic!("{what}: not a struct");
        };
        assert_eq!(
            layouter[handle].size, *span,
            "{what}: naga's layout and the struct's span disagree"
        );
        assert_eq!(
            l.size, *span as usize,
            "{what}: Rust size_of vs WGSL struct size (bytes)"
        );
        let named = |n: &str| !n.starts_with('_');
        for (field, offset) in l.fields.iter().filter(|(f, _)| named(f)) {
            let m = members
                .iter()
                .find(|m| m.name.as_deref() == Some(*field))
                .unwrap_or_else(|| panic!("{what}: Rust field {field} has no WGSL member"));
            assert_eq!(
                *offset, m.offset as usize,
                "{what}.{field}: Rust offset_of vs WGSL member offset (bytes)"
            );
        }
        for m in members {
            let name = m.name.as_deref().unwrap_or("");
            if named(name) {
                assert!(
                    l.fields.iter().any(|(f, _)| f == &name),
                    "{what}: WGSL member {name} has no Rust field"
                );
            }
        }
        checked.push(what);
    }
    eprintln!("parameter layouts checked: {}", checked.join(", "));
}
