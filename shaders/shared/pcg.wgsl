// PCG hash (O'Neill's RXS-M-XS output on one LCG step): a well-mixed u32 from a u32, the
// seeded noise of the simulator's world and camera (render.wgsl, world.wgsl). The host twins
// in sim/ compute the same function bit for bit.
fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}
