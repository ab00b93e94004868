//! Plain-text tables for diff reports (the CLI prints these; `--json` prints the structs).

use std::fmt::Write;

use crate::diff::{DiffReport, GroupStats};

fn opt_pct(v: Option<f64>) -> String {
    v.map(|p| format!("{p:.2}")).unwrap_or_else(|| "-".into())
}

/// Relative Frobenius: 0 printed as `0`, others in scientific notation, undefined as `undefined`.
pub fn fmt_rel(v: Option<f64>) -> String {
    match v {
        Some(0.0) => "0".into(),
        Some(r) => format!("{r:.4e}"),
        None => "undefined".into(),
    }
}

fn row(out: &mut String, g: &GroupStats) {
    let _ = writeln!(
        out,
        "{:<14} {:<14} {:>13} {:>13} {:>11} {:>13} {:>11} {:>12}",
        g.name,
        g.prefix.as_deref().unwrap_or(""),
        g.elements,
        g.identical_elements,
        opt_pct(g.identical_element_pct),
        format!("{}/{}", g.tensors_moved, g.tensors),
        opt_pct(g.identical_tensor_pct),
        if g.tensors == 0 {
            "-".to_string()
        } else {
            fmt_rel(g.rel_frobenius)
        },
    );
}

/// The group table, the total row, and every list of tensors that were not compared one to one.
/// With `per_tensor`, also one line per compared tensor.
pub fn render_diff(r: &DiffReport, per_tensor: bool) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "A: {}", r.a.display());
    let _ = writeln!(out, "B: {}", r.b.display());
    let _ = writeln!(
        out,
        "{:<14} {:<14} {:>13} {:>13} {:>11} {:>13} {:>11} {:>12}",
        "group",
        "prefix",
        "elements",
        "identical",
        "ident. %",
        "moved/tensors",
        "ident. t. %",
        "rel. Frob."
    );
    for g in &r.groups {
        row(&mut out, g);
    }
    row(&mut out, &r.total);
    let _ = writeln!(
        out,
        "(ident. % = bit-identical elements, the absorbed fraction; ident. t. % = tensors with no element changed; rel. Frob. = ||B-A||/||A|| in f64)"
    );
    uncompared(&mut out, r);
    if per_tensor {
        tensor_lines(&mut out, r);
    }
    out
}

/// The lists of tensors not compared one to one: one-sided, mismatched, second names.
fn uncompared(out: &mut String, r: &DiffReport) {
    let list = |out: &mut String, title: &str, items: Vec<String>| {
        if items.is_empty() {
            let _ = writeln!(out, "{title}: none");
        } else {
            let _ = writeln!(out, "{title}: {}", items.len());
            for i in items {
                let _ = writeln!(out, "  {i}");
            }
        }
    };
    list(
        out,
        "only in A",
        r.only_in_a
            .iter()
            .map(|t| format!("{} [{}] {} {:?}", t.name, t.group, t.dtype, t.shape))
            .collect(),
    );
    list(
        out,
        "only in B",
        r.only_in_b
            .iter()
            .map(|t| format!("{} [{}] {} {:?}", t.name, t.group, t.dtype, t.shape))
            .collect(),
    );
    list(
        out,
        "dtype/shape mismatch (not compared)",
        r.mismatched
            .iter()
            .map(|m| {
                format!(
                    "{} [{}] A {} {:?} vs B {} {:?}",
                    m.name, m.group, m.a_dtype, m.a_shape, m.b_dtype, m.b_shape
                )
            })
            .collect(),
    );
    list(
        out,
        "duplicate names counted once",
        r.duplicates
            .iter()
            .map(|d| format!("{} = {} ({})", d.name, d.same_as, d.evidence))
            .collect(),
    );
    list(
        out,
        "aliases that differ (counted separately)",
        r.divergent_duplicates
            .iter()
            .map(|d| format!("{} vs {} ({})", d.name, d.same_as, d.evidence))
            .collect(),
    );
}

/// One line per compared tensor.
fn tensor_lines(out: &mut String, r: &DiffReport) {
    let _ = writeln!(
        out,
        "{:<48} {:<12} {:>6} {:>12} {:>12} {:>12}",
        "tensor", "group", "dtype", "elements", "identical", "rel. Frob."
    );
    for t in &r.tensors {
        let rel = if t.identical_elements == t.elements {
            Some(0.0)
        } else {
            let x = t.moved_norm / t.base_norm;
            x.is_finite().then_some(x)
        };
        let _ = writeln!(
            out,
            "{:<48} {:<12} {:>6} {:>12} {:>12} {:>12}",
            t.name,
            t.group,
            t.dtype.name(),
            t.elements,
            t.identical_elements,
            fmt_rel(rel)
        );
    }
}
