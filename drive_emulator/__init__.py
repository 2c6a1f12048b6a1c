from drive_emulator.attach import attach as attach
