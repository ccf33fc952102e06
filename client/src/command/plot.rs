//! x
use anyhow::Result;
pub fn run(_a: &crate::cli::PlotArgs) -> Result<u8> {
    todo!()
}
