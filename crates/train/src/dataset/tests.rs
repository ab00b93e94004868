use super::*;

fn tiny() -> Dataset {
    Dataset {
        obs_dim: 2,
        act_dim: 1,
        observations: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
        actions: vec![0.5, -0.5, 1.0, -1.0, 0.0],
        rewards: vec![1.0, 2.0, 3.0, 4.0, 5.0],
        terminals: vec![false, true, false, false, false],
        timeouts: vec![false, false, false, true, false],
        meta: BTreeMap::from([("suite".into(), "t".into())]),
    }
}

#[test]
fn episodes_end_after_terminals_timeouts_and_the_last_row() {
    let d = tiny();
    assert_eq!(d.episodes(), vec![0..2, 2..4, 4..5]);
    assert_eq!(d.returns(), vec![3.0, 7.0, 5.0]);
    let demos = d.to_demos();
    assert_eq!(demos.demos.len(), 3);
    assert_eq!(demos.demos[1].obs, vec![4.0, 5.0, 6.0, 7.0]);
    assert_eq!(demos.demos[1].actions, vec![1.0, -1.0]);
    assert_eq!(demos.samples(), 5);
}

#[test]
fn safetensors_round_trip_keeps_every_bit_and_the_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.safetensors");
    let d = tiny();
    d.write(&p).unwrap();
    let back = Dataset::read(&p).unwrap();
    let mut want = d.clone();
    want.meta
        .insert("flowgate.format".into(), DATASET_FORMAT.into());
    assert_eq!(back, want);
}

#[test]
fn bad_inputs_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.safetensors");
    let mut d = tiny();
    d.actions[3] = 1.5;
    let e = d.write(&p).unwrap_err().to_string();
    assert!(
        e.contains("actions") && e.contains("row 3") && e.contains("1.5"),
        "{e}"
    );
    let mut d = tiny();
    d.observations[5] = f32::NAN;
    let e = d.write(&p).unwrap_err().to_string();
    assert!(
        e.contains("observations") && e.contains("row 2 column 1"),
        "{e}"
    );
    std::fs::write(&p, b"").unwrap();
    assert!(Dataset::read(&p).unwrap_err().to_string().contains("empty"));
    std::fs::write(&p, b"not a dataset at all").unwrap();
    let e = Dataset::read(&p).unwrap_err().to_string();
    assert!(e.contains("safetensors"), "{e}");
}

#[test]
fn npz_with_episode_starts_and_f64_columns_reads() {
    use npyz::WriterBuilder;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.npz");
    {
        let mut w = npyz::npz::NpzWriter::create(&p).unwrap();
        let opts = zip::write::FileOptions::default;
        let mut a = w
            .array::<f64>("observations", opts())
            .unwrap()
            .default_dtype()
            .shape(&[3, 2])
            .begin_nd()
            .unwrap();
        a.extend([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        a.finish().unwrap();
        let mut a = w
            .array::<f32>("actions", opts())
            .unwrap()
            .default_dtype()
            .shape(&[3, 1])
            .begin_nd()
            .unwrap();
        a.extend([0.1f32, 0.2, 0.3]).unwrap();
        a.finish().unwrap();
        let mut a = w
            .array::<bool>("episode_starts", opts())
            .unwrap()
            .default_dtype()
            .shape(&[3])
            .begin_nd()
            .unwrap();
        a.extend([true, false, true]).unwrap();
        a.finish().unwrap();
    }
    let d = Dataset::read(&p).unwrap();
    assert_eq!((d.obs_dim, d.act_dim, d.len()), (2, 1, 3));
    assert_eq!(d.episodes(), vec![0..2, 2..3]);
    assert_eq!(d.actions, vec![0.1, 0.2, 0.3]);
    assert_eq!(d.rewards, vec![0.0; 3]);
}

#[test]
fn dataset_header_metadata_came_out_in_a_different_order_on_every_write() {
    // The safetensors crate keeps metadata in a HashMap; the file must not inherit its order.
    let dir = tempfile::tempdir().unwrap();
    let mut d = tiny();
    for k in [
        "a", "env", "policy", "seed", "teacher", "z", "episodes", "version",
    ] {
        d.meta.insert(k.into(), format!("value of {k}"));
    }
    let mut files = Vec::new();
    for i in 0..6 {
        let p = dir.path().join(format!("d{i}.safetensors"));
        d.write(&p).unwrap();
        files.push(std::fs::read(&p).unwrap());
    }
    assert!(
        files.iter().all(|f| f == &files[0]),
        "bytes differ between writes"
    );
    let header_len = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&files[0][8..8 + header_len]).unwrap();
    let at = |k: &str| header.find(&format!("\"{k}\"")).unwrap();
    assert!(at("a") < at("env") && at("env") < at("seed") && at("seed") < at("z"));
}
