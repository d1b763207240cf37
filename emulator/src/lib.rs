//! Headless NES emulator core (filled by the emulator issue).
