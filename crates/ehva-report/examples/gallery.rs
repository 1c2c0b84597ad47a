//! Writes the sample report (every figure kind, synthetic data) to a folder:
//! `cargo run -p ehva-report --example gallery -- [OUT_DIR]` (default `reports/gallery`).

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "reports/gallery".to_string());
    let report = match ehva_report::demo::sample_report() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("gallery: {e}");
            std::process::exit(1);
        }
    };
    match report.write(&out) {
        Ok(files) => {
            println!("wrote {}", files.index_html.display());
            println!("wrote {}", files.summary_md.display());
            for f in &files.figures {
                let size = std::fs::metadata(f).map(|m| m.len()).unwrap_or(0);
                println!("wrote {} ({} kB)", f.display(), size / 1024);
            }
        }
        Err(e) => {
            eprintln!("gallery: {e}");
            std::process::exit(1);
        }
    }
}
