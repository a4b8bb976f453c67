oltc: TR9
