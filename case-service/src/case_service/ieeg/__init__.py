"""BIDS iEEG import: sidecar files, electrode placement, signals and display features."""
