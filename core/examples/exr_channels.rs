fn main() {
    let p = std::env::args().nth(1).unwrap();
    let (w, h, ch) = spade_core::image_io::read_exr_channels(&p).unwrap();
    println!("{w}x{h}");
    for (k, v) in &ch {
        let mx = v.iter().cloned().fold(f32::MIN, f32::max);
        let mn = v.iter().cloned().fold(f32::MAX, f32::min);
        println!("{k}: min {mn} max {mx}");
    }
}
