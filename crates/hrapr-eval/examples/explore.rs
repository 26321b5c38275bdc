fn main() {
    let r = hrapr_eval::reproduce::reproduce(
        "../shared/data/hr-apr-results".as_ref(),
        "DFNet",
        &hrapr_eval::reproduce::ReproduceConfig::paper(),
    )
    .unwrap();
    println!("{}", r.markdown());
    for s in &r.scenes {
        let h = s.report.hierarchical.as_ref().unwrap();
        let f = s.report.filter.as_ref().unwrap();
        println!(
            "{} retained {:.4} hier {:.4}/{:.4} steps {:.2} warn {:?}",
            s.settings.name,
            f.retained,
            h.metrics.median_t_m,
            h.metrics.median_r_deg,
            h.avg_steps,
            s.report.warnings
        );
    }
}
