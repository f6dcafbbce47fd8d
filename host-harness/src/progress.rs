//! Progress bars for long work (hidden when there is no terminal).

use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar of `n` steps labelled `what`.
pub fn bar(n: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(n);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}
