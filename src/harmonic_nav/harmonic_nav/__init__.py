"""Runner (no launch files), the hnav command line and the headless trainer."""
