//! Prints the Laplacian graph statistics of the default embedding on a folder.
use motiondb::core::bvh::{ParseLimits, parse};
use motiondb::core::index::IndexSettings;
use motiondb::core::matrix::Rows;
fn main() {
    let dir = std::env::args().nth(1).expect("DIR");
    let extra = std::env::args().nth(2).unwrap_or_else(|| "{}".into());
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    let clips: Vec<_> = files
        .iter()
        .map(|f| parse(&std::fs::read(f).unwrap(), &ParseLimits::default()).unwrap())
        .collect();
    let s = IndexSettings::from_json(&serde_json::from_str(&extra).unwrap())
        .unwrap()
        .check()
        .unwrap();
    let layout = s.features.layout(&clips[0].skeleton).unwrap();
    let mut all = Vec::new();
    for c in &clips {
        all.extend_from_slice(s.features.extract_with(&layout, c).unwrap().as_slice());
    }
    let x = Rows::new(all, layout.n_dims()).unwrap();
    let f = motiondb::core::embed::fit(&x, &s.embed).unwrap();
    let st = f.embedding.stats();
    println!(
        "landmarks {} components {} bridges {} edges {} c {:?}",
        st.landmarks, st.components, st.bridges, st.graph_edges, st.kernel_c
    );
    println!("eigenvalues {:?}", st.eigenvalues);
    // How concentrated is each coordinate? share of mean square carried by the top 1% of frames.
    for d in 0..f.coords.cols() {
        let mut v: Vec<f64> = f.coords.iter().map(|r| r[d] * r[d]).collect();
        v.sort_by(|a, b| b.total_cmp(a));
        let tot: f64 = v.iter().sum();
        let top: f64 = v[..v.len() / 100].iter().sum();
        println!(
            "dim {d}: top 1% of frames carry {:.0}% of the mean square",
            100.0 * top / tot
        );
    }
}
