"""Face data: rigs (procedural and from files), the 4D synthesiser, dataset readers, augmentation."""
