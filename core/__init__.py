"""Cross-cutting helpers shared by every part of optlib: errors, seeding, progress, versions."""
