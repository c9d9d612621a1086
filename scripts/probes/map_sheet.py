"""A contact sheet of what the highlight map finds (docs/spade2_map_sheet.jpg): for the first six
sequences of a split, frame 5: input | target | the pair's mask (luminance of input - target
above 0.1, the training mask) | the model's map | the model's output. A probe, twenty-second
session.

  python map_sheet.py DATA SPLIT MODEL.onnx OUT.png   (256x256 renders; the pypeers venv)
"""
import json, subprocess, sys, numpy as np, onnxruntime as ort
def load(p, w, h):
    r = subprocess.run(["ffmpeg","-loglevel","error","-i",p,"-f","rawvideo","-pix_fmt","rgb24","-"],capture_output=True,check=True).stdout
    return np.frombuffer(r, np.uint8).reshape(h, w, 3).astype(np.float32)/255
data, split, model, out = sys.argv[1:5]
s = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
lum = np.array([0.2126,0.7152,0.0722],np.float32)
rows=[]
seqs=[q for q in json.load(open(f"{data}/manifest.json"))["sequences"] if q["split"]==split][:6]
for q in seqs:
    x=load(f"{data}/{q['path']}/specular/0005.png",256,256); t=load(f"{data}/{q['path']}/diffuse/0005.png",256,256)
    d,h=s.run(None,{"specular":x.transpose(2,0,1)[None].copy()})
    m=((x-t)@lum>0.1).astype(np.float32)
    hh=h[0,0]
    rows.append(np.concatenate([x,t,np.repeat(m[...,None],3,2),np.repeat(hh[...,None],3,2),np.clip(d[0].transpose(1,2,0),0,1)],1))
    print(q['id'], q['scene'], q['material'], 'mask %.3f'%m.mean(), 'recall %.3f'%((hh>=0.5)[m>0].mean() if m.sum() else 0))
img=np.concatenate(rows,0)
H,W=img.shape[:2]
subprocess.run(["ffmpeg","-loglevel","error","-y","-f","rawvideo","-pix_fmt","rgb24","-s",f"{W}x{H}","-i","-",out],input=(img*255).round().astype(np.uint8).tobytes(),check=True)
