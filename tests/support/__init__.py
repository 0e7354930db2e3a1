"""Test and demo tooling outside the product packages: the browser driver (Playwright, a dev dependency), the
scripted scenarios the browser tests and screenshots seed, the screenshot script and a polling helper."""
