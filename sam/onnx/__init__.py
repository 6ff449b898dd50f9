"""SAM without PyTorch at run time: the matcher (and the ALIKED / SuperPoint extractors) exported to ONNX
(`samcli export onnx`, sam.onnx.export) and run on onnxruntime (`--runtime onnx`, sam.onnx.runtime). The optional
extra `pip install 'sam-matcher[onnx]'` brings onnx, onnxruntime and onnxscript."""
