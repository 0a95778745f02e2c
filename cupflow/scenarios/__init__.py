"""What a cup resists beyond the attachment solve: the ballooning envelope."""
