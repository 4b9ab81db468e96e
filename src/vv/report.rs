//! The run report as a self-contained HTML page (no script, no external asset):
//! the summary, per-condition bars (predicted vs observed success), the
//! reliability diagram, the confusion matrix of each strategy category, the
//! predicted-interval checks, the reliability table and the statements checked —
//! every chart an inline SVG drawn from the [`Report`].

use std::fmt::Write;

use super::metrics::{Proportion, Report, Verdict};

/// Escapes text for HTML.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn pct(v: f64) -> String {
    format!("{:.1}%", 100.0 * v)
}

fn prop(p: &Proportion) -> String {
    format!(
        "{} ({}/{}, 95% CI {}–{})",
        pct(p.rate),
        p.k,
        p.n,
        pct(p.lo),
        pct(p.hi)
    )
}

/// Per-condition bars: predicted mean success (grey) and observed (blue) with its interval.
pub fn condition_bars_svg(r: &Report) -> String {
    let n = r.conditions.len().max(1);
    let (w, h, left, bottom) = (80 * n + 60, 240usize, 40usize, 60usize);
    let ph = (h - bottom - 10) as f64;
    let y = |v: f64| 10.0 + ph * (1.0 - v.clamp(0.0, 1.0));
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-size=\"10\">"
    );
    for t in [0.0, 0.5, 1.0] {
        let _ = write!(
            s,
            "<line x1=\"{left}\" x2=\"{w}\" y1=\"{0:.1}\" y2=\"{0:.1}\" stroke=\"#ddd\"/><text x=\"2\" y=\"{1:.1}\">{2}</text>",
            y(t),
            y(t) + 3.0,
            pct(t)
        );
    }
    for (i, (name, c)) in r.conditions.iter().enumerate() {
        let x = left + 10 + 80 * i;
        let _ = write!(
            s,
            "<rect x=\"{x}\" y=\"{:.1}\" width=\"28\" height=\"{:.1}\" fill=\"#aaa\"><title>predicted {}</title></rect>",
            y(c.mean_p),
            ph - (y(c.mean_p) - 10.0),
            pct(c.mean_p)
        );
        let o = &c.success;
        let _ = write!(
            s,
            "<rect x=\"{}\" y=\"{:.1}\" width=\"28\" height=\"{:.1}\" fill=\"#3b6fb6\"><title>observed {}</title></rect>\
             <line x1=\"{2}\" x2=\"{2}\" y1=\"{:.1}\" y2=\"{:.1}\" stroke=\"#000\"/>",
            x + 30,
            y(o.rate),
            ph - (y(o.rate) - 10.0),
            prop(o),
            y(o.hi),
            y(o.lo),
        );
        let _ = write!(
            s,
            "<text x=\"{x}\" y=\"{}\" transform=\"rotate(20 {x} {})\">{}</text>",
            h - bottom + 14,
            h - bottom + 14,
            esc(name)
        );
    }
    s.push_str("</svg>");
    s
}

/// The reliability diagram: observed success rate per bin of predicted probability.
pub fn reliability_svg(r: &Report) -> String {
    let (size, m) = (260.0, 30.0);
    let sx = |v: f64| m + (size - 2.0 * m) * v;
    let sy = |v: f64| size - m - (size - 2.0 * m) * v;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{size}\" height=\"{size}\" font-size=\"10\">\
         <rect x=\"{m}\" y=\"{m}\" width=\"{0}\" height=\"{0}\" fill=\"none\" stroke=\"#999\"/>\
         <line x1=\"{1}\" y1=\"{2}\" x2=\"{3}\" y2=\"{4}\" stroke=\"#bbb\" stroke-dasharray=\"4\"/>\
         <text x=\"{m}\" y=\"{5}\">predicted P(success)</text><text x=\"2\" y=\"{m}\">observed</text>",
        size - 2.0 * m,
        sx(0.0),
        sy(0.0),
        sx(1.0),
        sy(1.0),
        size - 8.0
    );
    for b in r.fidelity.reliability_diagram.iter().filter(|b| b.n > 0) {
        let _ = write!(
            s,
            "<line x1=\"{0:.1}\" x2=\"{0:.1}\" y1=\"{1:.1}\" y2=\"{2:.1}\" stroke=\"#3b6fb6\"/>\
             <circle cx=\"{0:.1}\" cy=\"{3:.1}\" r=\"{4:.1}\" fill=\"#3b6fb6\"><title>p̄ {5}, observed {6}</title></circle>",
            sx(b.mean_p),
            sy(b.observed.lo),
            sy(b.observed.hi),
            sy(b.observed.rate),
            2.0 + (b.n as f64).sqrt().min(8.0),
            pct(b.mean_p),
            prop(&b.observed)
        );
    }
    s.push_str("</svg>");
    s
}

/// A confusion matrix as a heat map (rows: actual, columns: predicted).
pub fn confusion_svg(labels: &[String], counts: &[Vec<usize>]) -> String {
    let n = labels.len().max(1);
    let cell = 46usize;
    let off = 70usize;
    let size = off + cell * n + 10;
    let max = counts.iter().flatten().copied().max().unwrap_or(1).max(1) as f64;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{size}\" height=\"{size}\" font-size=\"10\">\
         <text x=\"{off}\" y=\"12\">predicted →</text><text x=\"2\" y=\"{}\">actual ↓</text>",
        off - 4
    );
    for (j, l) in labels.iter().enumerate() {
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\">{}</text><text x=\"2\" y=\"{}\">{}</text>",
            off + j * cell + 4,
            off - 16,
            esc(l),
            off + j * cell + cell / 2,
            esc(l)
        );
    }
    for (i, row) in counts.iter().enumerate() {
        for (j, &c) in row.iter().enumerate() {
            let a = c as f64 / max;
            let _ = write!(
                s,
                "<rect x=\"{}\" y=\"{}\" width=\"{cell}\" height=\"{cell}\" fill=\"rgba(59,111,182,{a:.2})\" stroke=\"#fff\"/>\
                 <text x=\"{}\" y=\"{}\">{c}</text>",
                off + j * cell,
                off + i * cell,
                off + j * cell + cell / 2 - 6,
                off + i * cell + cell / 2 + 4
            );
        }
    }
    s.push_str("</svg>");
    s
}

/// The whole page. `title` names the run; `meta` is shown as key/value rows.
pub fn html(title: &str, meta: &[(String, String)], r: &Report, notes: &[String]) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><title>{0}</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:70em}}table{{border-collapse:collapse}}\
         td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}}h2{{margin-top:1.6em}}</style></head>\
         <body><h1>{0}</h1><table>",
        esc(title)
    );
    for (k, v) in meta {
        let _ = write!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
    }
    let _ = write!(
        h,
        "<tr><th>trajectories</th><td>{}</td></tr><tr><th>success</th><td>{}</td></tr></table>",
        r.n,
        prop(&r.success)
    );
    h.push_str("<h2>Per condition</h2><table><tr><th>condition</th><th>observed success</th><th>mean predicted</th><th>fidelity (1 − Brier)</th></tr>");
    for (c, s) in &r.conditions {
        let f = r.fidelity.by_condition.get(c);
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            esc(c),
            prop(&s.success),
            pct(s.mean_p),
            f.map(|f| pct(f.fidelity)).unwrap_or_default()
        );
    }
    h.push_str("</table>");
    h.push_str(&condition_bars_svg(r));
    let f = &r.fidelity;
    let _ = write!(
        h,
        "<h2>Fidelity</h2><p>1 − Brier = {} (Brier {:.4}, n = {}; before the world model's calibration map: \
         Brier {:.4}, mean p {:.3}); calibration (reliability term) {:.4}, \
         resolution {:.4}, uncertainty {:.4}, refinement {:.4}.</p>",
        pct(f.overall.fidelity),
        f.overall.brier,
        f.overall.n,
        f.overall.brier_raw,
        f.overall.mean_p_raw,
        f.calibration,
        f.resolution,
        f.uncertainty,
        f.refinement
    );
    h.push_str(&reliability_svg(r));
    h.push_str("<h2>Correctness (strategies)</h2>");
    if r.correctness.is_empty() {
        h.push_str("<p>No strategy predictions in this run.</p>");
    }
    for c in &r.correctness {
        let _ = write!(
            h,
            "<h3>Category {}</h3><p>Predicted most likely strategy = actual: {}</p><table><tr><th>condition</th><th>correctness</th></tr>",
            esc(&c.category),
            prop(&c.overall)
        );
        for (k, p) in &c.by_condition {
            let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", esc(k), prop(p));
        }
        h.push_str("</table>");
        h.push_str(&confusion_svg(&c.labels, &c.confusion));
    }
    h.push_str("<h2>Predicted metric intervals</h2><table><tr><th>metric</th><th>actual inside the 5–95% interval</th><th>mean |error|</th></tr>");
    for m in &r.metric_intervals {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{:.3}</td></tr>",
            esc(&m.metric),
            prop(&m.inside),
            m.mean_abs_error
        );
    }
    h.push_str("</table><h2>Reliability (expectations)</h2>");
    if r.reliability.is_empty() {
        h.push_str("<p>No expectations in this run.</p>");
    } else {
        h.push_str("<table><tr><th>expectation</th><th>conformity with</th><th>without</th><th>success with</th><th>success without</th><th>performance hit</th></tr>");
        for row in &r.reliability {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                esc(&row.expectation),
                prop(&row.with),
                row.without.as_ref().map(prop).unwrap_or_else(|| "—".into()),
                prop(&row.success_with),
                row.success_without
                    .as_ref()
                    .map(prop)
                    .unwrap_or_else(|| "—".into()),
                row.performance_hit.map(pct).unwrap_or_else(|| "—".into())
            );
        }
        h.push_str("</table>");
    }
    h.push_str("<h2>Statements checked (coverage)</h2>");
    if r.coverage.is_empty() {
        h.push_str("<p>No general statements were checked (the run has no competency model with statements).</p>");
    } else {
        h.push_str("<table><tr><th>statement</th><th>claimed</th><th>n</th><th>observed (95% CI)</th><th>verdict</th><th>n needed</th></tr>");
        for c in &r.coverage {
            let v = match c.verdict {
                Verdict::Confirmed => "confirmed",
                Verdict::Refuted => "refuted at 95%",
                Verdict::NotEnoughData => "not enough data",
            };
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{:.3} [{:.3}, {:.3}]</td><td>{}</td><td>{:.3} [{:.3}, {:.3}]</td><td>{v}</td><td>{}</td></tr>",
                esc(&c.text),
                c.claimed[0],
                c.claimed[1],
                c.claimed[2],
                c.n,
                c.observed,
                c.observed_lo,
                c.observed_hi,
                c.n_needed
            );
        }
        h.push_str("</table>");
    }
    if !notes.is_empty() {
        h.push_str("<h2>Notes</h2><ul>");
        for n in notes {
            let _ = write!(h, "<li>{}</li>", esc(n));
        }
        h.push_str("</ul>");
    }
    h.push_str("</body></html>");
    h
}
