//! The shader loader's one preprocessing step: `// #include "shared/<file>.wgsl"` lines are
//! replaced by that file's text before a module is compiled.
//!
//! Why: WGSL has no imports, and the half-float codec, the pyramid filter and the PCG hash
//! were copied into each shader that needed them, so a fix to one copy could silently miss
//! the other (the twins would then disagree with one kernel only). One copy in
//! `shaders/shared/`, pasted in at load time, keeps them in step. The files are embedded with
//! `include_str!`, so the binary reads no shader files at run time; the include is textual
//! and flat (a shared file includes nothing), which is all the kernels need and keeps the
//! composed source what naga validates in `tests/shaders.rs`.

use std::borrow::Cow;

/// The files a shader may include, by the path it names them with.
pub const SHARED: &[(&str, &str)] = &[
    (
        "shared/half.wgsl",
        include_str!("../../shaders/shared/half.wgsl"),
    ),
    (
        "shared/pcg.wgsl",
        include_str!("../../shaders/shared/pcg.wgsl"),
    ),
    (
        "shared/pyramid_filter.wgsl",
        include_str!("../../shaders/shared/pyramid_filter.wgsl"),
    ),
];

const DIRECTIVE: &str = "// #include ";

/// `source` with every include line replaced by the named shared file; `Err` names an include
/// that is malformed or not in [`SHARED`]. A source without includes comes back borrowed.
pub fn compose(source: &str) -> Result<Cow<'_, str>, String> {
    if !source.contains(DIRECTIVE) {
        return Ok(Cow::Borrowed(source));
    }
    let mut out = String::with_capacity(source.len() * 2);
    for line in source.lines() {
        match line.trim_start().strip_prefix(DIRECTIVE) {
            Some(rest) => {
                let name = rest
                    .trim()
                    .strip_prefix('"')
                    .and_then(|r| r.strip_suffix('"'))
                    .ok_or_else(|| format!("malformed include line {line:?}"))?;
                let (_, text) = SHARED
                    .iter()
                    .find(|(n, _)| *n == name)
                    .ok_or_else(|| format!("include of unknown shared shader {name:?}"))?;
                out.push_str(text);
            }
            None => out.push_str(line),
        }
        out.push('\n');
    }
    Ok(Cow::Owned(out))
}

/// How a Rust parameter block is laid out, for the test that holds it against its WGSL twin
/// (`tests/shaders.rs`, by naga's layouter): the shader file, the WGSL struct's name, the
/// Rust size and every Rust field's name and offset. Fields named `_…` are padding and are
/// matched by size only. Built by [`param_layout!`](crate::param_layout), which refuses to
/// compile when a Rust field is left out.
#[derive(Clone, Copy, Debug)]
pub struct ParamLayout {
    /// The WGSL file that declares the struct.
    pub shader: &'static str,
    /// The struct's name in WGSL.
    pub wgsl_struct: &'static str,
    /// The struct's name in Rust.
    pub rust_struct: &'static str,
    /// The Rust struct's size, bytes.
    pub size: usize,
    /// Each field's name and byte offset in the Rust struct.
    pub fields: &'static [(&'static str, usize)],
}

/// `param_layout!(RustStruct, "file.wgsl", "WgslStruct", [field, …])`: a [`ParamLayout`] from
/// `size_of` and `offset_of!`. Every field must be named: the pattern below has no `..`.
#[macro_export]
macro_rules! param_layout {
    ($ty:ident, $shader:literal, $wgsl:literal, [$($field:ident),* $(,)?]) => {{
        const _: fn(&$ty) = |v| {
            let $ty { $($field: _),* } = v;
        };
        $crate::gpu::shader::ParamLayout {
            shader: $shader,
            wgsl_struct: $wgsl,
            rust_struct: stringify!($ty),
            size: ::std::mem::size_of::<$ty>(),
            fields: &[$((stringify!($field), ::std::mem::offset_of!($ty, $field))),*],
        }
    }};
}

/// Every parameter block of the `gpu` kernels (the simulator's are `sim::PARAM_LAYOUTS`).
pub fn param_layouts() -> Vec<ParamLayout> {
    [
        super::pyramid::PARAM_LAYOUTS,
        super::corners::PARAM_LAYOUTS,
        super::correlation::PARAM_LAYOUTS,
        super::distance::PARAM_LAYOUTS,
        super::warp::PARAM_LAYOUTS,
    ]
    .concat()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn includes_are_replaced_and_unknown_ones_refused() {
        let src = "a\n// #include \"shared/pcg.wgsl\"\nb\n";
        let out = compose(src).unwrap();
        assert!(out.contains("fn pcg("), "{out}");
        assert!(!out.contains("#include"), "{out}");
        assert!(out.starts_with("a\n") && out.ends_with("b\n"), "{out}");
        assert!(matches!(compose("x"), Ok(Cow::Borrowed("x"))));
        assert!(compose("// #include \"shared/nope.wgsl\"").is_err());
        assert!(compose("// #include shared/pcg.wgsl").is_err());
    }
}
