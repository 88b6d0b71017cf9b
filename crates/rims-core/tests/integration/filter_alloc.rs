//! Proof that the hot paths never allocate: `allocation_counter` wraps the system allocator
//! and counts per thread, so parallel test threads cannot interfere.

use allocation_counter::measure;
use rims_core::filter::{butter_sos, FilterKind, RotationFilter, RotationFilterSpec};

#[test]
fn the_counter_sees_allocations() {
    let info = measure(|| {
        let v: Vec<f64> = std::hint::black_box(vec![1.0; 16]);
        drop(v);
    });
    assert!(info.count_total > 0);
}

#[test]
fn process_block_and_retune_never_allocate() {
    let spec = RotationFilterSpec::bandstop(4, [0.8, 1.25])
        .with_second_harmonic(2, [0.8, 1.25])
        .with_lowpass(3, 0.5);
    let mut filter = RotationFilter::new(&spec, 200.0, 1.0).unwrap();
    let mut state = filter.new_state(4);
    let mut block = vec![0.0; 4 * 256];
    let rates: Vec<f64> = (0..256).map(|i| 0.25 + i as f64 * 0.01).collect();
    let sos = butter_sos(4, FilterKind::Bandstop, &[0.8, 1.25], 200.0).unwrap();
    let mut sos_state = sos.steady_state(9.81);
    let mut sos_block = vec![9.81; 256];

    let mut y = 0.0;
    let info = measure(|| {
        state.init_steady(&[9.81, 0.0, 9.81, 0.0]);
        for (i, x) in block.iter_mut().enumerate() {
            *x = (i as f64 * 0.37).sin();
        }
        for n in 0..1000 {
            filter.retune(0.25 + (n % 400) as f64 * 0.01);
            filter.retune_from_rate(2.0 + (n % 7) as f64 * 0.1);
            let mut frame = [9.81, 0.1, 9.81, -0.1];
            filter.process(&mut state, &mut frame);
            std::hint::black_box(frame);
        }
        filter.process_block(&mut state, &mut block);
        filter.process_block_retuned(&mut state, &mut block, &rates);
        state.reset();
        y = sos.process(&mut sos_state, 9.81);
        sos.process_block(&mut sos_state, &mut sos_block);
    });
    std::hint::black_box((&block, y, &sos_block));
    assert_eq!(
        info.count_total, 0,
        "hot paths allocated {} times",
        info.count_total
    );
}
