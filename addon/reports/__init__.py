"""Self-contained HTML run reports: tracking, recognition and segmentation with embedded PNG plots."""
