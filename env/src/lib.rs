//! Super Mario Bros environment (filled by the emulator issue).
