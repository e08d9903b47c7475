"""polyprune's hardware side: everything that acts, each part with an emulated twin."""
