//! The library's progress, drawn as indicatif bars on standard error.

use std::sync::Mutex;

use facetalk_pipeline::{Progress, Stage};
use indicatif::{ProgressBar, ProgressStyle};

/// One bar per stage while it runs.
#[derive(Default)]
pub struct Bars {
    bars: Mutex<Vec<(Stage, ProgressBar)>>,
}

impl Progress for Bars {
    fn update(&self, stage: Stage, done: usize, total: usize) {
        // Only long clips get an encoding bar; a short one is done before it would draw.
        if stage == Stage::Encode && total <= 2 {
            return;
        }
        let Ok(mut bars) = self.bars.lock() else {
            return;
        };
        let bar = match bars.iter().position(|(s, _)| *s == stage) {
            Some(i) => &bars[i].1,
            None => {
                let template = format!(
                    "{} [{{bar:40}}] {{pos}}/{{len}} {}, {{msg}} {{elapsed}} (eta {{eta}})",
                    stage.name(),
                    stage.unit()
                );
                let style = ProgressStyle::with_template(&template).expect("valid template");
                bars.push((stage, ProgressBar::new(0).with_style(style)));
                &bars[bars.len() - 1].1
            }
        };
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    }

    fn message(&self, stage: Stage, text: &str) {
        if let Ok(bars) = self.bars.lock()
            && let Some((_, bar)) = bars.iter().find(|(s, _)| *s == stage)
        {
            bar.set_message(text.to_string());
        }
    }

    fn finish(&self, stage: Stage) {
        if let Ok(mut bars) = self.bars.lock() {
            bars.retain(|(s, bar)| {
                if *s == stage {
                    bar.finish_and_clear();
                }
                *s != stage
            });
        }
    }
}
