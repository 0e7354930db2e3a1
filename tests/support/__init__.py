"""Test and demo tooling outside the product packages: the browser driver (Playwright, a dev dependency), the
scripted scenarios the browser tests seed, the demo run to its end, the README's screenshot script (of that
real run) and a polling helper."""
