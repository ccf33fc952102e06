//! `jservo plot`: PNG figures like the paper's Fig. 4–9 from a `jservo sim --out` CSV.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use plotters::prelude::*;
use plotters::style::FontStyle;

use jservo_wire::outln;

use crate::cli::{exit, PlotArgs};

/// The font is compiled in, so plotting needs no system font library.
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Most points drawn per series; longer runs are thinned evenly.
const MAX_POINTS: usize = 3000;

/// A parsed run: column name → values.
pub struct Run {
    columns: HashMap<String, Vec<f64>>,
    rows: usize,
}

impl Run {
    /// Parses a CSV written by `jservo sim --out`.
    pub fn parse(text: &str) -> Result<Run> {
        let mut lines = text.lines();
        let header = lines.next().context("the file is empty")?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names.first() != Some(&"t") {
            bail!("not a jservo sim CSV: the first column must be `t`");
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
        let rows = cols[0].len();
        if rows < 2 {
            bail!("the file has fewer than two data rows");
        }
        Ok(Run {
            columns: names.iter().map(|n| n.to_string()).zip(cols).collect(),
            rows,
        })
    }

    fn col(&self, name: &str) -> Result<&[f64]> {
        self.columns
            .get(name)
            .map(Vec::as_slice)
            .with_context(|| format!("the CSV has no column `{name}`"))
    }

    /// Columns whose names start with `prefix`, in header order is not kept by the map, so the
    /// caller gives the names.
    fn points(&self, name: &str) -> Result<Vec<(f64, f64)>> {
        let t = self.col("t")?;
        let y = self.col(name)?;
        let stride = self.rows.div_ceil(MAX_POINTS).max(1);
        Ok((0..self.rows)
            .step_by(stride)
            .map(|i| (t[i], y[i]))
            .collect())
    }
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
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// Short tick labels: no float noise like 0.30000000000000004.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e4).contains(&a) {
        format!("{v:.0e}")
    } else {
        let s = format!("{v:.3}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" {
            "0".to_owned()
        } else {
            s.to_owned()
        }
    }
}

fn draw(path: &Path, title: &str, panels: &[Panel]) -> Result<()> {
    let per_panel = if panels.len() == 1 { 420 } else { 330 };
    let height = per_panel * panels.len() as u32 + 60;
    let root = BitMapBackend::new(path, (1100, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 26))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, panel) in areas.iter().zip(panels) {
        let t_max = panel
            .series
            .iter()
            .flat_map(|s| s.points.last())
            .map(|p| p.0)
            .fold(0.0, f64::max)
            .max(1e-9);
        let (lo, hi) = y_range(panel);
        let mut builder = ChartBuilder::on(area);
        builder
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80);
        macro_rules! finish {
            ($chart:expr) => {{
                let mut chart = $chart;
                chart
                    .configure_mesh()
                    .x_desc("time [s]")
                    .y_desc(panel.y_label.as_str())
                    .y_label_formatter(&|v: &f64| tick(*v))
                    .x_label_formatter(&|v: &f64| tick(*v))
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
                        let c = s.color;
                        anno.label(s.label.as_str()).legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                        });
                    }
                }
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 13))
                    .draw()?;
            }};
        }
        if panel.log_y {
            finish!(builder.build_cartesian_2d(0.0..t_max, (lo..hi).log_scale())?);
        } else {
            finish!(builder.build_cartesian_2d(0.0..t_max, lo..hi)?);
        }
    }
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn series(run: &Run, name: &str, label: &str, color: RGBColor, dashed: bool) -> Result<Series> {
    Ok(Series {
        label: label.to_owned(),
        color,
        dashed,
        points: run.points(name)?,
    })
}

fn joint_names(run: &Run) -> Vec<String> {
    let mut names: Vec<(usize, String)> = run
        .columns
        .keys()
        .filter_map(|k| k.strip_prefix("q_").map(|n| n.to_owned()))
        .map(|n| {
            (
                jservo_model::kinematics::YOUBOT_JOINT_NAMES
                    .iter()
                    .position(|j| *j == n)
                    .unwrap_or(usize::MAX),
                n,
            )
        })
        .collect();
    names.sort();
    names.into_iter().map(|(_, n)| n).collect()
}

/// Makes the compiled-in font plotters' "sans-serif" (idempotent).
pub fn register_font() {
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
}

/// Renders every figure of `run` into `dir`; returns the files written.
pub fn render(run: &Run, dir: &Path) -> Result<Vec<PathBuf>> {
    register_font();
    fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut written = Vec::new();
    let mut out = |name: &str, title: &str, panels: Vec<Panel>| -> Result<()> {
        let path = dir.join(name);
        draw(&path, title, &panels)?;
        written.push(path);
        Ok(())
    };
    let axes = ["x", "y", "z"];

    let mut panels = Vec::new();
    for (i, a) in axes.iter().enumerate() {
        panels.push(Panel {
            y_label: format!("tip {a} [m]"),
            log_y: false,
            series: vec![
                series(
                    run,
                    &format!("{a}d"),
                    &format!("desired {a}"),
                    PALETTE[3],
                    true,
                )?,
                series(run, a, &format!("measured {a}"), PALETTE[i], false)?,
            ],
        });
    }
    out("tip.png", "Desired and measured tip position", panels)?;

    let mut err = Vec::new();
    for (i, a) in axes.iter().enumerate() {
        err.push(series(
            run,
            &format!("e{a}"),
            &format!("e{a}"),
            PALETTE[i],
            false,
        )?);
    }
    let norm: Vec<(f64, f64)> = {
        let (ex, ey, ez) = (run.points("ex")?, run.points("ey")?, run.points("ez")?);
        ex.iter()
            .zip(&ey)
            .zip(&ez)
            .map(|((a, b), c)| (a.0, (a.1 * a.1 + b.1 * b.1 + c.1 * c.1).sqrt()))
            .collect()
    };
    out(
        "error.png",
        "Tip error (desired − true tip)",
        vec![
            Panel {
                y_label: "error [m]".into(),
                log_y: false,
                series: err,
            },
            Panel {
                y_label: "‖e‖ [m] (log)".into(),
                log_y: true,
                series: vec![Series {
                    label: "‖e‖".into(),
                    color: PALETTE[0],
                    dashed: false,
                    points: norm,
                }],
            },
        ],
    )?;

    let joints = joint_names(run);
    for (file, prefix, title, unit) in [
        ("joints.png", "q_", "Joint positions", "q [m, rad]"),
        (
            "rates.png",
            "w_",
            "Joint-rate commands (control signals)",
            "ω [m/s, rad/s]",
        ),
    ] {
        let s = joints
            .iter()
            .enumerate()
            .map(|(i, n)| series(run, &format!("{prefix}{n}"), n, PALETTE[i % 8], false))
            .collect::<Result<Vec<_>>>()?;
        out(
            file,
            title,
            vec![Panel {
                y_label: unit.into(),
                log_y: false,
                series: s,
            }],
        )?;
    }

    let mut jpanels = Vec::new();
    for a in axes {
        let mut s = Vec::new();
        for c in 0..joints.len() {
            s.push(series(
                run,
                &format!("j_{a}{c}"),
                &joints[c],
                PALETTE[c % 8],
                false,
            )?);
            s.push(series(
                run,
                &format!("jhat_{a}{c}"),
                "",
                PALETTE[c % 8],
                true,
            )?);
        }
        jpanels.push(Panel {
            y_label: format!("row {a}"),
            log_y: false,
            series: s,
        });
    }
    out(
        "jacobian.png",
        "Jacobian entries per row: true J (solid) and estimate J-hat (dashed), by joint",
        jpanels,
    )?;

    let t = run.col("t")?;
    let stride = run.rows.div_ceil(MAX_POINTS).max(1);
    let jerr: Vec<(f64, f64)> = (0..run.rows)
        .step_by(stride)
        .map(|k| {
            let mut sum = 0.0;
            for a in axes {
                for c in 0..joints.len() {
                    let j = run.columns[&format!("j_{a}{c}")][k];
                    let jh = run.columns[&format!("jhat_{a}{c}")][k];
                    sum += (j - jh) * (j - jh);
                }
            }
            (t[k], sum.sqrt())
        })
        .collect();
    out(
        "jacobian_error.png",
        "Jacobian estimation error",
        vec![Panel {
            y_label: "‖J − J-hat‖_F".into(),
            log_y: false,
            series: vec![Series {
                label: "‖J − J-hat‖_F".into(),
                color: PALETTE[3],
                dashed: false,
                points: jerr,
            }],
        }],
    )?;

    let inn = axes
        .iter()
        .enumerate()
        .map(|(i, a)| series(run, &format!("v{a}"), &format!("v{a}"), PALETTE[i], false))
        .collect::<Result<Vec<_>>>()?;
    out(
        "innovation.png",
        "Innovation sequence v = Υ − H·J-hat",
        vec![Panel {
            y_label: "v [m/s]".into(),
            log_y: false,
            series: inn,
        }],
    )?;

    out(
        "filter.png",
        "Fading factor and covariance",
        vec![
            Panel {
                y_label: "λ (log)".into(),
                log_y: true,
                series: vec![series(run, "lambda", "λ", PALETTE[4], false)?],
            },
            Panel {
                y_label: "trace P (log)".into(),
                log_y: true,
                series: vec![series(run, "trace_p", "tr P", PALETTE[5], false)?],
            },
        ],
    )?;
    Ok(written)
}

/// Runs `jservo plot`; returns the exit code.
pub fn run(args: &PlotArgs) -> Result<u8> {
    let text = fs::read_to_string(&args.csv)
        .with_context(|| format!("cannot read {}", args.csv.display()))?;
    let run = Run::parse(&text).with_context(|| format!("{}", args.csv.display()))?;
    for path in render(&run, &args.out)? {
        outln!("{}", path.display());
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
            ("t,x\n1\n", "fields"),
            ("t,x\n1,zz\n2,3\n", "not a number"),
            ("t,x\n1,2\n", "fewer than two"),
        ] {
            let err = Run::parse(text).err().expect(text);
            assert!(format!("{err:#}").contains(want), "{text:?}: {err:#}");
        }
    }

    #[test]
    fn missing_columns_are_named() {
        let run = Run::parse("t,x\n0,1\n1,2\n").unwrap();
        let dir = std::env::temp_dir().join(format!("jservo-plot-test-{}", std::process::id()));
        let err = render(&run, &dir).err().unwrap();
        assert!(format!("{err:#}").contains("no column"), "{err:#}");
        let _ = fs::remove_dir_all(dir);
    }
}
