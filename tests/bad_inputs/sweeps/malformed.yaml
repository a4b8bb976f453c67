name: [unclosed
seed: 1
