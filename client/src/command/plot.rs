//! `jservo plot`: PNG figures like the paper's Fig. 4–9 from a `jservo sim --out` CSV.
//!
//! Every sample is represented: where a series has more samples than the figure has room for,
//! each bin of samples is drawn as its minimum and its maximum (in the order they occurred), so
//! a one-step spike shows at its full height. Tick labels are rounded to the axis' step, dashed
//! curves have dashed legends, and a panel with nothing to draw says why in the picture.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::FontStyle;

use jservo_record::channels::Topic;
use jservo_record::codec;
use jservo_record::file::Recording;
use jservo_wire::outln;

use crate::cli::{exit, PlotArgs};
use crate::command::columns::{self, AXES};
use crate::command::UsageError;

/// The font is compiled in, so plotting needs no system font library.
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Most points drawn per series (the plot is 1100 px wide: two points per pixel column at most).
const MAX_POINTS: usize = 2000;

/// Draws the series' legend in the chart's corner `$pos`, one look for every figure.
macro_rules! legend {
    ($chart:expr, $pos:expr, $size:expr) => {
        $chart
            .configure_series_labels()
            .position($pos)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", $size))
            .draw()?
    };
}
pub(crate) use legend;

/// A parsed run: column name → values.
pub struct Run {
    columns: HashMap<String, Vec<f64>>,
    /// The robot's joints, in joint-vector order.
    joints: Vec<columns::Joint>,
    /// The run knows the truth (a simulation): the error is target − true tip, and the true
    /// Jacobian is there. A live recording knows only what the loop believed.
    truth: bool,
}

impl Run {
    /// Parses a CSV written by `jservo sim --out`.
    pub fn parse(text: &str) -> Result<Run> {
        let mut lines = text.lines();
        let header = lines.next().context("the file is empty")?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names.first() == Some(&"t") {
            bail!(
                "written by an older jservo (columns without units): re-run `jservo sim --out` \
                 to plot it"
            );
        }
        if names.first() != Some(&columns::TIME) {
            bail!(
                "not a jservo sim CSV: the first column must be `{}`",
                columns::TIME
            );
        }
        let mut cols: Vec<Vec<f64>> = vec![Vec::new(); names.len()];
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != names.len() {
                bail!(
                    "line {}: {} fields, the header has {}",
                    i + 2,
                    fields.len(),
                    names.len()
                );
            }
            for (col, f) in cols.iter_mut().zip(fields) {
                let v: f64 = f
                    .trim()
                    .parse()
                    .with_context(|| format!("line {}: `{f}` is not a number", i + 2))?;
                col.push(v);
            }
        }
        if cols[0].len() < 2 {
            bail!("the file has fewer than two data rows");
        }
        let joints = columns::joints_of_header(&names);
        if joints.is_empty() {
            bail!("the header names no joint (no `q_` column)");
        }
        Ok(Run {
            columns: names.iter().map(|n| n.to_string()).zip(cols).collect(),
            joints,
            truth: true,
        })
    }

    /// The columns of a recording (`jservod --record`, `jservo record`, `jservo sim
    /// --record`) of a robot with `joints`, named as the CSV's; every step kept.
    pub fn from_recording(rec: &Recording, joints: Vec<columns::Joint>) -> Result<Run> {
        let n = joints.len();
        if n == 0 {
            bail!("the recording's configuration names no joint");
        }
        let mut cols: HashMap<String, Vec<f64>> = HashMap::new();
        let mut push = |name: String, v: f64| cols.entry(name).or_default().push(v);
        let mut truth = None;
        let mut unit = None;
        let mut steps = [0usize; 3];
        rec.for_each(|topic, _, v| -> Result<()> {
            match topic {
                Topic::Tip => {
                    steps[0] += 1;
                    let has_truth = !v["true_error"].is_null();
                    truth.get_or_insert(has_truth);
                    push(columns::TIME.to_owned(), codec::num(&v["t"], "t")?);
                    let target = codec::nums::<3>(&v["target"], "target")?;
                    let tip = codec::nums::<3>(&v["tip"], "tip")?;
                    let error = if has_truth {
                        codec::nums::<3>(&v["true_error"], "true_error")?
                    } else {
                        codec::nums::<3>(&v["error"], "error")?
                    };
                    for (i, a) in AXES.iter().enumerate() {
                        push(columns::target(a), target[i]);
                        push(columns::tip(a), tip[i]);
                        push(columns::error(a), error[i]);
                    }
                }
                Topic::Joints => {
                    steps[1] += 1;
                    let q = codec::numbers(&v["q"], n, "q")?;
                    let w = codec::numbers(&v["omega"], n, "omega")?;
                    for (i, j) in joints.iter().enumerate() {
                        push(columns::q(j), q[i]);
                        push(columns::rate(j), w[i]);
                    }
                }
                Topic::Estimate => {
                    steps[2] += 1;
                    let u = *unit.get_or_insert(match v["estimator"].as_str() {
                        Some("stkf-paper" | "broyden") => "m_per_s",
                        _ => "m",
                    });
                    let jh = codec::number_rows(&v["j_hat"], n, "j_hat")?;
                    let j = if v["j_true"].is_null() {
                        None
                    } else {
                        Some(codec::number_rows(&v["j_true"], n, "j_true")?)
                    };
                    let inn = codec::nums::<3>(&v["innovation"], "innovation")?;
                    for (r, a) in AXES.iter().enumerate() {
                        for (c, joint) in joints.iter().enumerate() {
                            push(columns::jacobian("jhat", a, joint), jh[r][c]);
                            if let Some(j) = &j {
                                push(columns::jacobian("j", a, joint), j[r][c]);
                            }
                        }
                        push(columns::innovation(a, u), inn[r]);
                    }
                    push(
                        columns::LAMBDA.to_owned(),
                        codec::num(&v["lambda"], "lambda")?,
                    );
                    push(
                        columns::TRACE_P.to_owned(),
                        codec::num(&v["trace_p"], "trace_p")?,
                    );
                }
                _ => {}
            }
            Ok(())
        })?;
        // A file cut short (a crash) may end inside a step: keep the whole steps.
        let n = steps.into_iter().min().unwrap_or(0);
        if n < 2 {
            bail!("the recording has fewer than two steps");
        }
        for c in cols.values_mut() {
            c.truncate(n);
        }
        // The steps before the first tip frame hold a zero tip and target (no frame yet): not
        // drawn, or every path would start with a line from the origin.
        let zero = |i: usize| {
            AXES.iter()
                .all(|a| cols.get(&columns::tip(a)).is_some_and(|c| c[i] == 0.0))
        };
        let first = (0..n).find(|&i| !zero(i)).unwrap_or(0);
        if n - first < 2 {
            bail!("the recording has fewer than two steps with a tip frame");
        }
        for c in cols.values_mut() {
            c.drain(..first);
        }
        // Time from the recording's first drawn step, whatever its clock (a daemon's uptime, a
        // simulation's task time that starts at minus the excitation).
        if let Some(t) = cols.get_mut(columns::TIME) {
            let t0 = t[0];
            t.iter_mut().for_each(|v| *v -= t0);
        }
        Ok(Run {
            columns: cols,
            joints,
            truth: truth.unwrap_or(false),
        })
    }

    fn col(&self, name: &str) -> Result<&[f64]> {
        self.columns
            .get(name)
            .map(Vec::as_slice)
            .with_context(|| format!("the CSV has no column `{name}`"))
    }

    fn has(&self, name: &str) -> bool {
        self.columns.contains_key(name)
    }

    /// Column `name` against time, every sample represented ([`envelope`]).
    fn points(&self, name: &str) -> Result<Vec<(f64, f64)>> {
        Ok(envelope(self.col(columns::TIME)?, self.col(name)?))
    }

    /// A series computed from the columns row by row, against time.
    fn derived(&self, f: impl Fn(usize) -> f64) -> Result<Vec<(f64, f64)>> {
        let t = self.col(columns::TIME)?;
        let y: Vec<f64> = (0..t.len()).map(f).collect();
        Ok(envelope(t, &y))
    }
}

/// At most [`MAX_POINTS`] points that keep every extreme: the samples are cut into equal bins
/// and each bin gives its smallest and its largest finite value, in time order. Short series
/// come back whole.
pub fn envelope(t: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    if n <= MAX_POINTS {
        return (0..n).map(|i| (t[i], y[i])).collect();
    }
    let bins = MAX_POINTS / 2;
    let mut out = Vec::with_capacity(MAX_POINTS);
    for b in 0..bins {
        let (lo, hi) = (b * n / bins, (b + 1) * n / bins);
        let mut min: Option<usize> = None;
        let mut max: Option<usize> = None;
        for i in lo..hi {
            if !y[i].is_finite() {
                continue;
            }
            if min.is_none_or(|m| y[i] < y[m]) {
                min = Some(i);
            }
            if max.is_none_or(|m| y[i] > y[m]) {
                max = Some(i);
            }
        }
        let (Some(a), Some(c)) = (min, max) else {
            continue;
        };
        let (first, second) = if a <= c { (a, c) } else { (c, a) };
        out.push((t[first], y[first]));
        if second != first {
            out.push((t[second], y[second]));
        }
    }
    out
}

struct Series {
    label: String,
    color: RGBColor,
    dashed: bool,
    points: Vec<(f64, f64)>,
}

struct Panel {
    y_label: String,
    log_y: bool,
    series: Vec<Series>,
    /// Said in the panel when it has nothing to draw (all zero, or nothing positive on a log
    /// axis): why that is.
    if_empty: String,
}

impl Panel {
    fn new(y_label: impl Into<String>, log_y: bool, series: Vec<Series>) -> Panel {
        Panel {
            y_label: y_label.into(),
            log_y,
            series,
            if_empty: String::new(),
        }
    }

    fn if_empty(mut self, why: &str) -> Panel {
        self.if_empty = why.to_owned();
        self
    }

    /// Whether any sample can be drawn and means something.
    fn has_data(&self) -> bool {
        self.series
            .iter()
            .flat_map(|s| &s.points)
            .any(|&(_, y)| y.is_finite() && if self.log_y { y > 0.0 } else { y != 0.0 })
    }
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn y_range(panel: &Panel) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in &panel.series {
        for &(_, y) in &s.points {
            if y.is_finite() && (!panel.log_y || y > 0.0) {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
    }
    if !lo.is_finite() {
        return if panel.log_y {
            (1e-12, 1.0)
        } else {
            (-1.0, 1.0)
        };
    }
    if panel.log_y {
        return (lo * 0.5, hi * 2.0);
    }
    // A flat series gets a band around it, not a zero-height axis.
    let pad = ((hi - lo) * 0.05)
        .max(hi.abs().max(lo.abs()) * 1e-3)
        .max(1e-12);
    (lo - pad, hi + pad)
}

/// A tick label on a linear axis from `lo` to `hi`, rounded to the precision of its ticks
/// (about ten per axis): `0` for a zero that arithmetic made `-6e-17`, `0.25` not
/// `0.25000000001`, `1.5e-5` on an axis of micro-metres.
pub fn tick(v: f64, lo: f64, hi: f64) -> String {
    let span = (hi - lo).abs();
    let step = if span > 0.0 {
        span / 10.0
    } else {
        v.abs().max(1.0)
    };
    // The step's own decimal place, one finer so neighbouring ticks differ.
    let place = step.log10().floor() as i32 - 1;
    if v.abs() < step * 1e-6 {
        return "0".to_owned();
    }
    let big = lo.abs().max(hi.abs());
    if (1e-3..1e5).contains(&big) && place >= -6 {
        let decimals = (-place).max(0) as usize;
        let s = format!("{v:.decimals$}");
        let s = if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            s
        };
        return if s == "-0" { "0".to_owned() } else { s };
    }
    // Scientific, with as many mantissa digits as the step needs at this magnitude.
    let mag = v.abs().log10().floor() as i32;
    let digits = (mag - place).clamp(0, 6) as usize;
    let s = format!("{v:.digits$e}");
    match s.split_once('e') {
        Some((m, e)) if m.contains('.') => {
            format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
        }
        _ => s,
    }
}

/// A tick label on a log axis: 1, 2 and 5 times a power of ten are labelled, the other grid
/// lines are not (plotters puts one at every integer multiple, and 6 7 8 9 10 overlap).
pub fn log_tick(v: f64) -> String {
    let a = v.abs();
    let mantissa = a / 10f64.powf(a.log10().floor());
    if ![1.0, 2.0, 5.0, 10.0]
        .iter()
        .any(|m| (mantissa - m).abs() < 1e-6 * m)
    {
        return String::new();
    }
    if (1e-3..1e4).contains(&a) {
        jservo_core::human::sig(v, 2)
    } else {
        format!("{v:.0e}")
    }
}

/// Draws `panels` into `path`; returns what the empty panels say.
fn draw(path: &Path, title: &str, panels: &[Panel]) -> Result<Vec<String>> {
    let mut notes = Vec::new();
    let per_panel = if panels.len() == 1 { 420 } else { 330 };
    let height = per_panel * panels.len() as u32 + 60;
    write_png(path, (1100, height), |root| {
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 26))?;
        let areas = root.split_evenly((panels.len(), 1));
        for (area, panel) in areas.iter().zip(panels) {
            let t_min = panel
                .series
                .iter()
                .flat_map(|s| s.points.first())
                .map(|p| p.0)
                .fold(0.0, f64::min);
            let t_max = panel
                .series
                .iter()
                .flat_map(|s| s.points.last())
                .map(|p| p.0)
                .fold(0.0, f64::max)
                .max(t_min + 1e-9);
            let (lo, hi) = y_range(panel);
            let empty = !panel.has_data();
            let mut builder = ChartBuilder::on(area);
            builder
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(90);
            macro_rules! finish {
                ($chart:expr, $ytick:expr) => {{
                    let mut chart = $chart;
                    chart
                        .configure_mesh()
                        .x_desc("time [s]")
                        .y_desc(panel.y_label.as_str())
                        .y_label_formatter(&$ytick)
                        .x_label_formatter(&|v: &f64| tick(*v, t_min, t_max))
                        .label_style(("sans-serif", 15))
                        .axis_desc_style(("sans-serif", 17))
                        .draw()?;
                    for s in &panel.series {
                        // Width 1: plotters draws wider polylines with miter spikes at sharp turns.
                        let style = s.color.stroke_width(1);
                        let anno = if s.dashed {
                            chart.draw_series(DashedLineSeries::new(
                                s.points.iter().copied(),
                                8,
                                5,
                                style,
                            ))?
                        } else {
                            chart.draw_series(LineSeries::new(s.points.iter().copied(), style))?
                        };
                        if !s.label.is_empty() {
                            // The legend's sample is drawn the way the curve is: dashed or solid.
                            let (c, dashed) = (s.color, s.dashed);
                            anno.label(s.label.as_str()).legend(move |(x, y)| {
                                let style = c.stroke_width(2);
                                let (a, b) = ((x, y), (x + 26, y));
                                if dashed {
                                    DashedPathElement::new(vec![a, b], 8, 5, style).into_dyn()
                                } else {
                                    PathElement::new(vec![a, b], style).into_dyn()
                                }
                            });
                        }
                    }
                    if !empty && panel.series.iter().any(|s| !s.label.is_empty()) {
                        legend!(chart, SeriesLabelPosition::UpperRight, 13);
                    }
                }};
            }
            if panel.log_y {
                finish!(
                    builder.build_cartesian_2d(t_min..t_max, (lo..hi).log_scale())?,
                    |v: &f64| log_tick(*v)
                );
            } else {
                finish!(
                    builder.build_cartesian_2d(t_min..t_max, lo..hi)?,
                    |v: &f64| tick(*v, lo, hi)
                );
            }
            if empty {
                let (_, h) = area.dim_in_pixel();
                let why = if panel.if_empty.is_empty() {
                    "nothing to show: every sample is zero or missing"
                } else {
                    panel.if_empty.as_str()
                };
                notes.push(format!("{}`: {why}", panel.y_label));
                area.draw_text(
                    why,
                    &("sans-serif", 20).into_font().color(&RGBColor(120, 0, 0)),
                    (90 + 20, (h / 2) as i32),
                )?;
            }
        }
        root.present()?;
        Ok(notes)
    })
}

fn series(run: &Run, name: &str, label: &str, color: RGBColor, dashed: bool) -> Result<Series> {
    Ok(Series {
        label: label.to_owned(),
        color,
        dashed,
        points: run.points(name)?,
    })
}

/// Draws a `size` picture with `draw` into memory, then writes it to `path` as PNG, atomically
/// (a symlink planted at `path` is replaced, never written through).
pub fn write_png<T>(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<T>,
) -> Result<T> {
    use image::ImageEncoder;
    let mut pixels = vec![0u8; w as usize * h as usize * 3];
    let out = {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        draw(&root)?
    };
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&pixels, w, h, image::ColorType::Rgb8)
        .with_context(|| format!("cannot encode {}", path.display()))?;
    jservo_wire::files::write_atomically(path, &png, 0o644)?;
    Ok(out)
}

/// Makes the compiled-in font plotters' "sans-serif" (idempotent).
pub fn register_font() {
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
}

/// Renders every figure of `run` into `dir`; returns the files written, each with what its
/// empty panels say (also written into the picture).
pub fn render(run: &Run, dir: &Path) -> Result<Vec<(PathBuf, Vec<String>)>> {
    register_font();
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = Vec::new();
    let mut out = |name: &str, title: &str, panels: Vec<Panel>| -> Result<()> {
        let path = dir.join(name);
        let notes = draw(&path, title, &panels)?;
        written.push((path, notes));
        Ok(())
    };

    tip_figure(run, &mut out)?;
    error_figure(run, &mut out)?;
    joint_figures(run, &mut out)?;
    if run.truth {
        jacobian_figures(run, &mut out)?;
    } else {
        live_jacobian_figure(run, &mut out)?;
    }
    innovation_figure(run, &mut out)?;
    filter_figure(run, &mut out)?;

    let path = dir.join("path.png");
    draw_paths(run, &path)?;
    written.push((path, Vec::new()));
    Ok(written)
}

/// `tip.png`: each axis, target and measured.
fn tip_figure(run: &Run, out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>) -> Result<()> {
    let mut panels = Vec::new();
    for (i, a) in AXES.iter().enumerate() {
        panels.push(Panel::new(
            format!("tip {a} [m]"),
            false,
            vec![
                series(
                    run,
                    &columns::target(a),
                    &format!("target {a}"),
                    PALETTE[3],
                    true,
                )?,
                series(
                    run,
                    &columns::tip(a),
                    &format!("measured {a}"),
                    PALETTE[i],
                    false,
                )?,
            ],
        ));
    }
    out("tip.png", "Target and measured tip position", panels)?;
    Ok(())
}

/// `error.png`: the error per axis and its norm.
fn error_figure(
    run: &Run,
    out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>,
) -> Result<()> {
    let mut err = Vec::new();
    for (i, a) in AXES.iter().enumerate() {
        err.push(series(
            run,
            &columns::error(a),
            &format!("e{a}"),
            PALETTE[i],
            false,
        )?);
    }
    let e: Vec<&[f64]> = AXES
        .iter()
        .map(|a| run.col(&columns::error(a)))
        .collect::<Result<_>>()?;
    let norm =
        run.derived(|k| (e[0][k] * e[0][k] + e[1][k] * e[1][k] + e[2][k] * e[2][k]).sqrt())?;
    out(
        "error.png",
        if run.truth {
            "Tip error (target − true tip)"
        } else {
            "Tip error (target − tip as the loop believed it: a live run has no truth)"
        },
        vec![
            Panel::new("error [m]", false, err).if_empty("no error: the tip sat on the target"),
            Panel::new(
                "‖e‖ [m] (log)",
                true,
                vec![Series {
                    label: "‖e‖".into(),
                    color: PALETTE[0],
                    dashed: false,
                    points: norm,
                }],
            )
            .if_empty("no error: the tip sat on the target"),
        ],
    )?;
    Ok(())
}

/// `joints.png`, `rates.png`: one line per joint, named by the robot.
fn joint_figures(
    run: &Run,
    out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>,
) -> Result<()> {
    for (file, title, unit, name) in [
        (
            "joints.png",
            "Joint positions",
            "q [m or rad]",
            columns::q as fn(&columns::Joint) -> String,
        ),
        (
            "rates.png",
            "Joint-rate commands (control signals)",
            "rate [m/s or rad/s]",
            columns::rate,
        ),
    ] {
        let s = (run.joints.iter().enumerate())
            .map(|(i, j)| series(run, &name(j), &j.name, PALETTE[i % 8], false))
            .collect::<Result<Vec<_>>>()?;
        out(file, title, vec![Panel::new(unit, false, s)])?;
    }
    Ok(())
}

/// `jacobian.png` of a live run: no true Jacobian to compare with, so the estimate
/// itself, per entry.
fn live_jacobian_figure(
    run: &Run,
    out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>,
) -> Result<()> {
    // A live run: no true Jacobian to compare with; the estimate itself, per entry.
    let mut jpanels = Vec::new();
    for a in AXES {
        let s = (run.joints.iter().enumerate())
            .map(|(c, j)| {
                series(
                    run,
                    &columns::jacobian("jhat", a, j),
                    &j.name,
                    PALETTE[c % 8],
                    false,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        jpanels.push(Panel::new(format!("row {a}: J-hat"), false, s));
    }
    out(
        "jacobian.png",
        "Jacobian estimate per entry (a live run has no true Jacobian to compare with)",
        jpanels,
    )?;
    Ok(())
}

/// `innovation.png`: measured minus predicted motion, in the estimator's unit.
fn innovation_figure(
    run: &Run,
    out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>,
) -> Result<()> {
    let (unit, axis_unit) = if run.has(&columns::innovation("x", "m")) {
        ("m", "m")
    } else {
        ("m_per_s", "m/s")
    };
    let inn = AXES
        .iter()
        .enumerate()
        .map(|(i, a)| {
            series(
                run,
                &columns::innovation(a, unit),
                &format!("ν{a}"),
                PALETTE[i],
                false,
            )
        })
        .collect::<Result<Vec<_>>>()?;
    out(
        "innovation.png",
        "Innovation: measured minus predicted tip motion",
        vec![Panel::new(format!("ν [{axis_unit}]"), false, inn)
            .if_empty("no innovation: this estimator (`model`) predicts nothing")],
    )?;
    Ok(())
}

/// `filter.png`: the fading factor and the covariance's trace.
fn filter_figure(
    run: &Run,
    out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>,
) -> Result<()> {
    out(
        "filter.png",
        "Fading factor and covariance",
        vec![
            Panel::new(
                "λ (log)",
                true,
                vec![series(run, columns::LAMBDA, "λ", PALETTE[4], false)?],
            )
            .if_empty("no fading factor: this estimator is not a Kalman filter"),
            Panel::new(
                "trace P (log)",
                true,
                vec![series(run, columns::TRACE_P, "tr P", PALETTE[5], false)?],
            )
            .if_empty(
                "tr P is zero throughout: this estimator keeps no covariance (`model`, `broyden`)",
            ),
        ],
    )?;
    Ok(())
}

/// The true Jacobian is known: the estimate's error per entry, and its norm.
fn jacobian_figures(
    run: &Run,
    out: &mut impl FnMut(&str, &str, Vec<Panel>) -> Result<()>,
) -> Result<()> {
    // One panel per task row, one line per joint: the estimate's error Ĵ − J, which is what
    // the estimator is judged by (16 overlaid curves of J and Ĵ per panel were unreadable).
    let mut jpanels = Vec::new();
    for a in AXES {
        let mut s = Vec::new();
        for (c, joint) in run.joints.iter().enumerate() {
            let j = run.col(&columns::jacobian("j", a, joint))?;
            let jh = run.col(&columns::jacobian("jhat", a, joint))?;
            s.push(Series {
                label: joint.name.clone(),
                color: PALETTE[c % 8],
                dashed: false,
                points: run.derived(|k| jh[k] - j[k])?,
            });
        }
        jpanels.push(
            Panel::new(format!("row {a}: J-hat − J"), false, s)
                .if_empty("J-hat equals J throughout (the `model` estimator, or an exact start)"),
        );
    }
    out(
        "jacobian.png",
        "Jacobian estimate minus truth, per entry (m per m or per rad of each joint)",
        jpanels,
    )?;

    let pairs: Vec<(&[f64], &[f64])> = AXES
        .iter()
        .flat_map(|a| run.joints.iter().map(move |j| (*a, j)))
        .map(|(a, j)| {
            Ok((
                run.col(&columns::jacobian("j", a, j))?,
                run.col(&columns::jacobian("jhat", a, j))?,
            ))
        })
        .collect::<Result<_>>()?;
    let jerr = run.derived(|k| {
        pairs
            .iter()
            .map(|(j, jh)| (j[k] - jh[k]) * (j[k] - jh[k]))
            .sum::<f64>()
            .sqrt()
    })?;
    out(
        "jacobian_error.png",
        "Jacobian estimation error",
        vec![Panel::new(
            "‖J − J-hat‖_F",
            false,
            vec![Series {
                label: "‖J − J-hat‖_F".into(),
                color: PALETTE[3],
                dashed: false,
                points: jerr,
            }],
        )
        .if_empty("J-hat equals J throughout (the `model` estimator, or an exact start)")],
    )?;
    Ok(())
}

/// The tip's path against the target's in three projections (every sample drawn).
fn draw_paths(run: &Run, path: &Path) -> Result<()> {
    write_png(path, (1500, 560), |root| {
        root.fill(&WHITE)?;
        let root = root.titled(
            "Tip path against the target (projections of the 3-D path)",
            ("sans-serif", 26),
        )?;
        let areas = root.split_evenly((1, 3));
        for (area, (a, b)) in areas.iter().zip([(0, 1), (0, 2), (1, 2)]) {
            let (ta, tb) = (
                run.col(&columns::target(AXES[a]))?,
                run.col(&columns::target(AXES[b]))?,
            );
            let (pa, pb) = (
                run.col(&columns::tip(AXES[a]))?,
                run.col(&columns::tip(AXES[b]))?,
            );
            let finite = |v: &&f64| v.is_finite();
            let range = |u: &[f64], v: &[f64]| {
                let lo = u
                    .iter()
                    .chain(v)
                    .filter(finite)
                    .fold(f64::INFINITY, |m, x| m.min(*x));
                let hi = u
                    .iter()
                    .chain(v)
                    .filter(finite)
                    .fold(f64::NEG_INFINITY, |m, x| m.max(*x));
                if lo.is_finite() {
                    let pad = ((hi - lo) * 0.05).max(1e-3);
                    (lo - pad, hi + pad)
                } else {
                    (-1.0, 1.0)
                }
            };
            let (xlo, xhi) = range(ta, pa);
            let (ylo, yhi) = range(tb, pb);
            let mut chart = ChartBuilder::on(area)
                .margin(14)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
            chart
                .configure_mesh()
                .x_desc(format!("{} [m]", AXES[a]))
                .y_desc(format!("{} [m]", AXES[b]))
                .x_label_formatter(&|v: &f64| tick(*v, xlo, xhi))
                .y_label_formatter(&|v: &f64| tick(*v, ylo, yhi))
                .label_style(("sans-serif", 15))
                .axis_desc_style(("sans-serif", 17))
                .draw()?;
            let pts = |u: &[f64], v: &[f64]| -> Vec<(f64, f64)> {
                u.iter()
                    .zip(v)
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .map(|(x, y)| (*x, *y))
                    .collect()
            };
            let style = PALETTE[3].stroke_width(1);
            chart
                .draw_series(DashedLineSeries::new(pts(ta, tb), 8, 5, style))?
                .label("target")
                .legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 26, y)], 8, 5, style)
                });
            let style = PALETTE[0].stroke_width(1);
            chart
                .draw_series(LineSeries::new(pts(pa, pb), style))?
                .label("tip")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 26, y)], style));
            let start = pts(pa, pb).first().copied();
            if let Some(p) = start {
                chart.draw_series(std::iter::once(Circle::new(p, 5, PALETTE[2].filled())))?;
            }
            legend!(chart, SeriesLabelPosition::UpperRight, 13);
        }
        root.present()?;
        Ok(())
    })
}

/// Runs `jservo plot`; returns the exit code.
pub fn run(args: &PlotArgs) -> Result<u8> {
    use jservo_wire::files::{read_bounded, RECORDING_MAX_BYTES};
    // An input that cannot be what it is given as is a usage error, as for `replay`.
    let bytes = read_bounded(&args.csv, RECORDING_MAX_BYTES, "a CSV or a recording")
        .map_err(|e| UsageError(e.0))?;
    let run = if bytes.starts_with(b"\x89MCAP") {
        let rec = Recording::from_bytes(bytes)
            .map_err(|e| UsageError(format!("{}{}", args.csv.display(), e.0)))?;
        let config = rec
            .config()
            .map_err(|e| UsageError(format!("{}: {}", args.csv.display(), e.0)))?;
        Run::from_recording(&rec, columns::joints_of_config(&config))
            .map_err(|e| UsageError(format!("{}: {e:#}", args.csv.display())))?
    } else {
        let text = String::from_utf8(bytes).map_err(|_| {
            UsageError(format!(
                "{} is neither a CSV nor an MCAP file",
                args.csv.display()
            ))
        })?;
        Run::parse(&text).map_err(|e| UsageError(format!("{}: {e:#}", args.csv.display())))?
    };
    for (path, notes) in render(&run, &args.out)? {
        outln!("{}", path.display());
        for note in notes {
            outln!("  nothing to show in `{note}");
        }
    }
    Ok(exit::OK)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_csv_is_refused_with_a_reason() {
        for (text, want) in [
            ("", "empty"),
            ("a,b\n1,2\n3,4\n", "first column"),
            ("t,x\n1,2\n3,4\n", "older jservo"),
            ("t_s,x\n1\n", "fields"),
            ("t_s,x\n1,zz\n2,3\n", "not a number"),
            ("t_s,x\n1,2\n", "fewer than two"),
        ] {
            let err = Run::parse(text).err().expect(text);
            assert!(format!("{err:#}").contains(want), "{text:?}: {err:#}");
        }
    }

    #[test]
    fn a_spike_survives_the_envelope_and_the_ends_are_kept() {
        let n = 100_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let mut y = vec![1.0; n];
        y[54_321] = 68.7;
        y[77_777] = -3.0;
        let e = envelope(&t, &y);
        assert!(e.len() <= MAX_POINTS, "{}", e.len());
        let max = e.iter().map(|p| p.1).fold(f64::MIN, f64::max);
        let min = e.iter().map(|p| p.1).fold(f64::MAX, f64::min);
        assert_eq!((max, min), (68.7, -3.0));
        assert!(e.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
        assert_eq!(e[0].0, 0.0);
        // Short series are not touched.
        assert_eq!(envelope(&t[..10], &y[..10]).len(), 10);
    }

    #[test]
    fn ticks_are_rounded_to_the_axis_step() {
        assert_eq!(tick(-6e-17, -0.5, 0.5), "0");
        assert_eq!(tick(0.30000000000000004, 0.0, 1.0), "0.3");
        assert_eq!(tick(0.25, 0.0, 1.0), "0.25");
        assert_eq!(tick(1.5e-5, 0.0, 4e-5), "1.5e-5");
        assert_eq!(tick(2e-5, 0.0, 4e-5), "2e-5");
        assert_eq!(tick(12.0, 0.0, 20.0), "12");
        assert_eq!(tick(1.2345, 1.2, 1.3), "1.234");
        assert_eq!(log_tick(1e-6), "1e-6");
        assert_eq!(log_tick(0.5), "0.5");
        assert_eq!(log_tick(20.0), "20");
        assert_eq!(log_tick(7.0), "", "only 1, 2, 5 per decade");
    }

    #[test]
    fn missing_columns_are_named() {
        let err = Run::parse("t_s,x\n0,1\n1,2\n").err().unwrap();
        assert!(format!("{err:#}").contains("no joint"), "{err:#}");
        let run = Run::parse("t_s,q_a_rad\n0,1\n1,2\n").unwrap();
        let dir = std::env::temp_dir().join(format!("jservo-plot-test-{}", std::process::id()));
        let err = render(&run, &dir).err().unwrap();
        assert!(format!("{err:#}").contains("no column"), "{err:#}");
        let _ = fs::remove_dir_all(dir);
    }
}
