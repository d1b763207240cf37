//! Instruction semantics and cycle counts of the CPU, run on a flat 64 KiB test bus that
//! counts one cycle per access.

use super::*;

struct TestBus {
    mem: Box<[u8; 65536]>,
    cycles: u64,
}
impl Bus for TestBus {
    fn read(&mut self, addr: u16) -> u8 {
        self.cycles += 1;
        self.mem[addr as usize]
    }
    fn write(&mut self, addr: u16, value: u8) {
        self.cycles += 1;
        self.mem[addr as usize] = value;
    }
    fn idle(&mut self) {
        self.cycles += 1;
    }
}

/// Loads `prog` at $0600 and returns a CPU about to run it.
fn setup(prog: &[u8]) -> (Cpu, TestBus) {
    let mut bus = TestBus {
        mem: Box::new([0; 65536]),
        cycles: 0,
    };
    bus.mem[0x600..0x600 + prog.len()].copy_from_slice(prog);
    bus.mem[0xFFFE] = 0x00;
    bus.mem[0xFFFF] = 0x07; // BRK/IRQ vector $0700
    bus.mem[0xFFFA] = 0x00;
    bus.mem[0xFFFB] = 0x08; // NMI vector $0800
    let cpu = Cpu {
        pc: 0x0600,
        ..Cpu::default()
    };
    (cpu, bus)
}

/// Runs `n` instructions; returns the cycles each took.
fn run(cpu: &mut Cpu, bus: &mut TestBus, n: usize) -> Vec<u64> {
    (0..n)
        .map(|_| {
            let c = bus.cycles;
            cpu.step(bus);
            bus.cycles - c
        })
        .collect()
}

#[test]
fn loads_stores_and_flags() {
    // LDA #$00; LDA #$80; LDX #$7F; STX $10; LDY $10; STY $0200; TAX; INX
    let (mut c, mut b) = setup(&[
        0xA9, 0x00, 0xA9, 0x80, 0xA2, 0x7F, 0x86, 0x10, 0xA4, 0x10, 0x8C, 0x00, 0x02, 0xAA, 0xE8,
    ]);
    run(&mut c, &mut b, 1);
    assert_eq!(c.p & (FLAG_Z | FLAG_N), FLAG_Z);
    run(&mut c, &mut b, 1);
    assert_eq!(c.p & (FLAG_Z | FLAG_N), FLAG_N);
    let cyc = run(&mut c, &mut b, 6);
    assert_eq!(cyc, vec![2, 3, 3, 4, 2, 2]);
    assert_eq!(
        (c.a, c.x, c.y, b.mem[0x10], b.mem[0x200]),
        (0x80, 0x81, 0x7F, 0x7F, 0x7F)
    );
}

#[test]
fn adc_sbc_cmp_bit() {
    // CLC; LDA #$50; ADC #$50 -> $A0, V=1 N=1 C=0
    let (mut c, mut b) = setup(&[0x18, 0xA9, 0x50, 0x69, 0x50]);
    run(&mut c, &mut b, 3);
    assert_eq!(c.a, 0xA0);
    assert_eq!(c.p & (FLAG_V | FLAG_N | FLAG_C), FLAG_V | FLAG_N);
    // SEC; LDA #$50; SBC #$F0 -> $60, C=0, V=0
    let (mut c, mut b) = setup(&[0x38, 0xA9, 0x50, 0xE9, 0xF0]);
    run(&mut c, &mut b, 3);
    assert_eq!((c.a, c.p & (FLAG_C | FLAG_V)), (0x60, 0));
    // Decimal flag is stored but ADC stays binary: SED; CLC; LDA #$09; ADC #$01 -> $0A
    let (mut c, mut b) = setup(&[0xF8, 0x18, 0xA9, 0x09, 0x69, 0x01]);
    run(&mut c, &mut b, 4);
    assert_eq!(c.a, 0x0A);
    assert!(c.p & FLAG_D != 0);
    // LDA #$40; CMP #$40 (Z,C); CMP #$41 (N, !C); BIT $10 with $10=$C0 -> N V, Z (A&M==0)
    let (mut c, mut b) = setup(&[0xA9, 0x40, 0xC9, 0x40, 0xC9, 0x41, 0xA9, 0x01, 0x24, 0x10]);
    b.mem[0x10] = 0xC0;
    run(&mut c, &mut b, 2);
    assert_eq!(c.p & (FLAG_Z | FLAG_C | FLAG_N), FLAG_Z | FLAG_C);
    run(&mut c, &mut b, 1);
    assert_eq!(c.p & (FLAG_Z | FLAG_C | FLAG_N), FLAG_N);
    run(&mut c, &mut b, 2);
    assert_eq!(c.p & (FLAG_Z | FLAG_V | FLAG_N), FLAG_Z | FLAG_V | FLAG_N);
}

#[test]
fn shifts_and_rmw() {
    // LDA #$81; ASL A (C=1, $02); ROR A ($81, C=0); LSR $10 ; ROL $10 ; INC $10 ; DEC $11
    let (mut c, mut b) = setup(&[
        0xA9, 0x81, 0x0A, 0x6A, 0x46, 0x10, 0x26, 0x10, 0xE6, 0x10, 0xC6, 0x11,
    ]);
    b.mem[0x10] = 0x03;
    run(&mut c, &mut b, 2);
    assert_eq!((c.a, c.p & FLAG_C), (0x02, FLAG_C));
    run(&mut c, &mut b, 1);
    assert_eq!((c.a, c.p & FLAG_C), (0x81, 0));
    let cyc = run(&mut c, &mut b, 4);
    assert_eq!(cyc, vec![5, 5, 5, 5]);
    // 3 >> 1 = 1 (C=1); rol -> 3 (C=0); inc -> 4
    assert_eq!(b.mem[0x10], 4);
    assert_eq!(b.mem[0x11], 0xFF);
    assert!(c.p & FLAG_N != 0);
}

#[test]
fn cycle_counts_with_page_crossing() {
    // LDX #$01; LDA $02FF,X (cross: 5); LDA $0200,X (4); STA $0200,X (5);
    // LDY #$01; LDA ($10),Y with ptr $02FF (cross: 6); STA ($10),Y (6); INC $0200,X (7)
    // LDA ($20,X) (6); JMP ($0300) (5)
    let prog = [
        0xA2, 0x01, 0xBD, 0xFF, 0x02, 0xBD, 0x00, 0x02, 0x9D, 0x00, 0x02, 0xA0, 0x01, 0xB1, 0x10,
        0x91, 0x10, 0xFE, 0x00, 0x02, 0xA1, 0x20, 0x6C, 0xFF, 0x03,
    ];
    let (mut c, mut b) = setup(&prog);
    b.mem[0x10] = 0xFF;
    b.mem[0x11] = 0x02;
    // JMP ($03FF): low byte from $03FF, high byte from $0300 (page-wrap bug).
    b.mem[0x3FF] = 0x34;
    b.mem[0x300] = 0x12;
    b.mem[0x400] = 0x99;
    let cyc = run(&mut c, &mut b, 10);
    assert_eq!(cyc, vec![2, 5, 4, 5, 2, 6, 6, 7, 6, 5]);
    assert_eq!(c.pc, 0x1234);
}

#[test]
fn branch_timing() {
    // $0600: LDX #$00 ; BNE +2 (not taken, 2) ; BEQ +0 (taken, 3)
    let (mut c, mut b) = setup(&[0xA2, 0x00, 0xD0, 0x02, 0xF0, 0x00]);
    assert_eq!(run(&mut c, &mut b, 3), vec![2, 2, 3]);
    // Taken branch crossing a page: put BEQ at $06FD with offset +$10 -> $070F.
    let (mut c, mut b) = setup(&[]);
    b.mem[0x6FD] = 0xF0;
    b.mem[0x6FE] = 0x10;
    c.pc = 0x6FD;
    c.p |= FLAG_Z;
    assert_eq!(run(&mut c, &mut b, 1), vec![4]);
    assert_eq!(c.pc, 0x070F);
    // Backward branch to itself: BMI -2 with N set loops forever, 3 cycles each.
    let (mut c, mut b) = setup(&[0x30, 0xFE]);
    c.p |= FLAG_N;
    assert_eq!(run(&mut c, &mut b, 2), vec![3, 3]);
    assert_eq!(c.pc, 0x600);
}

#[test]
fn stack_calls_interrupts() {
    // JSR $0610 ; (at $0610) PHA ; PLA ; PHP ; PLP ; RTS  then BRK at $0603
    let mut prog = vec![0x20, 0x10, 0x06, 0x00, 0xEA];
    prog.resize(0x10, 0xEA);
    prog.extend_from_slice(&[0x48, 0x68, 0x08, 0x28, 0x60]);
    let (mut c, mut b) = setup(&prog);
    c.a = 0x42;
    let cyc = run(&mut c, &mut b, 6);
    assert_eq!(cyc, vec![6, 3, 4, 3, 4, 6]);
    assert_eq!((c.pc, c.s, c.a), (0x0603, 0xFD, 0x42));
    assert_eq!((b.mem[0x1FD], b.mem[0x1FC]), (0x06, 0x02)); // return address - 1
    // BRK: 7 cycles, pushes PC+2 and P with B set, vector $0700; RTI returns.
    b.mem[0x700] = 0x40;
    assert_eq!(run(&mut c, &mut b, 1), vec![7]);
    assert_eq!(c.pc, 0x0700);
    assert_eq!(b.mem[0x1FB] & (FLAG_B | FLAG_U), FLAG_B | FLAG_U);
    assert_eq!((b.mem[0x1FD], b.mem[0x1FC]), (0x06, 0x05));
    assert!(c.p & FLAG_I != 0);
    assert_eq!(run(&mut c, &mut b, 1), vec![6]);
    assert_eq!(c.pc, 0x0605);
    // NMI entry: 7 cycles, B clear on the stack, vector $0800.
    let before = b.cycles;
    c.nmi(&mut b);
    assert_eq!(b.cycles - before, 7);
    assert_eq!(c.pc, 0x0800);
    assert_eq!(b.mem[0x100 | (c.s.wrapping_add(1)) as usize] & FLAG_B, 0);
}

#[test]
fn unofficial_opcodes() {
    let (mut c, mut b) = setup(&[
        0xA7, 0x10, // LAX $10
        0x87, 0x11, // SAX $11
        0xC7, 0x12, // DCP $12
        0xE7, 0x13, // ISC $13
        0x07, 0x14, // SLO $14
        0x27, 0x15, // RLA $15
        0x47, 0x16, // SRE $16
        0x67, 0x17, // RRA $17
        0xEB, 0x01, // SBC #$01 (unofficial)
        0x0B, 0x80, // ANC #$80
        0x4B, 0xFF, // ALR #$FF
        0x6B, 0xFF, // ARR #$FF
        0xCB, 0x01, // AXS #$01
        0x1A, 0x80, 0x00, 0x04, 0x10, 0x14, 0x10, 0x0C, 0x00, 0x02, 0x1C, 0xFF, 0x02, // NOPs
    ]);
    b.mem[0x10] = 0x0F;
    b.mem[0x12] = 0x10;
    b.mem[0x13] = 0x00;
    b.mem[0x14] = 0x40;
    b.mem[0x15] = 0x01;
    b.mem[0x16] = 0x02;
    b.mem[0x17] = 0x02;
    run(&mut c, &mut b, 1);
    assert_eq!((c.a, c.x), (0x0F, 0x0F));
    run(&mut c, &mut b, 1);
    assert_eq!(b.mem[0x11], 0x0F);
    run(&mut c, &mut b, 1); // $12 -> $0F, CMP A=$0F => Z, C
    assert_eq!(b.mem[0x12], 0x0F);
    assert_eq!(c.p & (FLAG_Z | FLAG_C), FLAG_Z | FLAG_C);
    run(&mut c, &mut b, 1); // $13 -> 1; A = $0F - 1 (C set) = $0E
    assert_eq!((b.mem[0x13], c.a), (1, 0x0E));
    run(&mut c, &mut b, 1); // $14 -> $80; A = $0E | $80
    assert_eq!((b.mem[0x14], c.a), (0x80, 0x8E));
    run(&mut c, &mut b, 1); // $15 rol (C=0) -> 2; A = $8E & 2 = 2
    assert_eq!((b.mem[0x15], c.a), (0x02, 0x02));
    run(&mut c, &mut b, 1); // $16 lsr -> 1; A = 2 ^ 1 = 3
    assert_eq!((b.mem[0x16], c.a), (0x01, 0x03));
    run(&mut c, &mut b, 1); // $17 ror (C=0) -> 1, C=0; A = 3 + 1 = 4
    assert_eq!((b.mem[0x17], c.a), (0x01, 0x04));
    run(&mut c, &mut b, 1); // SBC #1 with C=0: 4 - 1 - 1 = 2
    assert_eq!(c.a, 0x02);
    run(&mut c, &mut b, 1); // ANC: A = 2 & $80 = 0, C = 0
    assert_eq!((c.a, c.p & FLAG_C), (0, 0));
    c.a = 0x03;
    run(&mut c, &mut b, 1); // ALR: (3 & FF) >> 1 = 1, C=1
    assert_eq!((c.a, c.p & FLAG_C), (1, FLAG_C));
    c.a = 0xC0;
    run(&mut c, &mut b, 1); // ARR: ($C0 >> 1) | C<<7 = $E0; C = bit6 = 1; V = b6^b5 = 0
    assert_eq!((c.a, c.p & (FLAG_C | FLAG_V)), (0xE0, FLAG_C));
    c.a = 0x0F;
    c.x = 0x07;
    run(&mut c, &mut b, 1); // AXS: X = (A & X) - 1 = 6, C = 1
    assert_eq!((c.x, c.p & FLAG_C), (6, FLAG_C));
    let pc0 = c.pc;
    assert_eq!(run(&mut c, &mut b, 6), vec![2, 2, 3, 4, 4, 5]);
    assert_eq!(c.pc, pc0 + 13);
}

#[test]
fn jam_halts_with_error() {
    let (mut c, mut b) = setup(&[0xEA, 0x02, 0xEA]);
    run(&mut c, &mut b, 2);
    let e = c.error().copied().expect("jammed");
    assert_eq!(
        e,
        CpuError::Jam {
            opcode: 0x02,
            pc: 0x0601
        }
    );
    assert!(
        e.to_string()
            .starts_with("cpu halted on jam opcode 0x02 at 0x0601")
    );
    run(&mut c, &mut b, 5);
    assert_eq!(c.pc, 0x0601);
}
