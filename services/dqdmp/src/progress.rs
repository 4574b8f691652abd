//! Progress of a long command: a bar (indicatif) when stdout is a terminal, plain lines when
//! it is not (a log file, a pipe, a test), so that a person sees motion and a script sees
//! lines it can read.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::time::Duration;

/// Whether stdout is a terminal a person watches.
pub fn interactive() -> bool {
    std::io::stdout().is_terminal()
}

/// One task's progress, 0 to 100 %.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
    /// Plain mode prints a line every `step` (as a fraction); `None`: nothing.
    step: Option<f64>,
    last: Option<f64>,
}

impl Progress {
    /// A bar labelled `label` on a terminal; otherwise a line every `step` (0.2: at 0, 20, ..
    /// 100 %), or none with `None`.
    pub fn new(label: &str, step: Option<f64>) -> Self {
        let bar = interactive().then(|| {
            let b = ProgressBar::new(1000);
            // The template is a constant: a mistake in it shows in the first run of the demo.
            if let Ok(style) = ProgressStyle::with_template(
                "   {msg} [{bar:40.cyan/blue}] {percent:>3} % {elapsed_precise}",
            ) {
                b.set_style(style.progress_chars("=> "));
            }
            b.set_message(label.to_owned());
            b.enable_steady_tick(Duration::from_millis(100));
            b
        });
        Self {
            bar,
            step,
            last: None,
        }
    }

    /// Sets the progress to `fraction` (clamped to 0..1).
    pub fn set(&mut self, fraction: f64) {
        let f = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        match &self.bar {
            Some(b) => b.set_position((f * 1000.0).round() as u64),
            None => {
                let Some(step) = self.step else { return };
                if self
                    .last
                    .is_none_or(|l| f - l >= step || (f >= 1.0 && l < 1.0))
                {
                    self.last = Some(f);
                    println!("   {:>3.0} %", f * 100.0);
                }
            }
        }
    }

    /// Removes the bar (plain mode: nothing more to print).
    pub fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}

/// A table of `rows` under `head`, columns padded to their widest cell, for the summaries
/// long commands end with.
pub fn table(head: &[&str], rows: &[Vec<String>]) -> String {
    let cols = head.len();
    let mut w: Vec<usize> = head.iter().map(|h| h.chars().count()).collect();
    for r in rows {
        for (i, c) in r.iter().enumerate().take(cols) {
            w[i] = w[i].max(c.chars().count());
        }
    }
    let line = |cells: Vec<&str>| {
        let mut s = String::from("   ");
        for (i, c) in cells.iter().enumerate() {
            let pad = w[i].saturating_sub(c.chars().count());
            if i == 0 {
                s.push_str(c);
                s.push_str(&" ".repeat(pad));
            } else {
                s.push_str("  ");
                s.push_str(&" ".repeat(pad));
                s.push_str(c);
            }
        }
        s.trim_end().to_owned()
    };
    let mut out = vec![line(head.to_vec())];
    out.push(format!(
        "   {}",
        w.iter()
            .map(|n| "-".repeat(*n))
            .collect::<Vec<_>>()
            .join("  ")
    ));
    for r in rows {
        out.push(line(r.iter().map(String::as_str).collect()));
    }
    out.join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_aligns_columns_to_the_widest_cell() {
        let t = table(
            &["what", "value", "limit"],
            &[
                vec!["relative pose".into(), "0.012 mm".into(), "1 mm".into()],
                vec!["tau".into(), "1.25".into(), String::new()],
            ],
        );
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines[0], "   what              value  limit");
        assert_eq!(lines[1], "   -------------  --------  -----");
        assert_eq!(lines[2], "   relative pose  0.012 mm   1 mm");
        assert_eq!(lines[3], "   tau                1.25");
    }
}
