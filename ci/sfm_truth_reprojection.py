#!/usr/bin/env python3
"""Is a reconstruction's error in the solver or in its observations? Re-triangulates every track of a COLMAP text
model with the TRUE cameras (and then with the model's own) and prints the reprojection error of the model's
observations under each. When the true cameras explain the observations as well as the model's do, the model
sits within the noise of its keypoints: its pose error comes from how weakly the tracks constrain the cameras,
and only more precise or more numerous observations can lower it, not a better optimiser. Standard library only.

    python3 ci/sfm_truth_reprojection.py MODEL_DIR TRUTH_DIR

MODEL_DIR and TRUTH_DIR hold cameras.txt and images.txt (e.g. `heapscan sfm --out` and a `heap` fixture's
truth/); images are matched by name.
"""
import sys, math
def quat_to_R(qw,qx,qy,qz):
    return [[1-2*(qy*qy+qz*qz), 2*(qx*qy-qz*qw), 2*(qx*qz+qy*qw)],
            [2*(qx*qy+qz*qw), 1-2*(qx*qx+qz*qz), 2*(qy*qz-qx*qw)],
            [2*(qx*qz-qy*qw), 2*(qy*qz+qx*qw), 1-2*(qx*qx+qy*qy)]]
def read_cams(path):
    cams={}
    for l in open(path):
        if l.startswith('#') or not l.strip(): continue
        p=l.split(); cams[p[0]]=(p[1],[float(x) for x in p[4:]])
    return cams
def read_images(path):
    imgs={}; lines=[l for l in open(path) if not l.startswith('#')]
    for i in range(0,len(lines)-1,2):
        p=lines[i].split()
        if len(p)<10: continue
        q=[float(x) for x in p[1:5]]; t=[float(x) for x in p[5:8]]
        obs=lines[i+1].split()
        o=[(float(obs[k]),float(obs[k+1]),int(obs[k+2])) for k in range(0,len(obs),3)]
        imgs[p[9]]=(quat_to_R(*q),t,p[8],o)
    return imgs
def K_of(model,params):
    if model=='PINHOLE': fx,fy,cx,cy=params[:4]; return fx,fy,cx,cy,0,0
    if model=='SIMPLE_PINHOLE': f,cx,cy=params[:3]; return f,f,cx,cy,0,0
    if model=='SIMPLE_RADIAL': f,cx,cy,k=params[:4]; return f,f,cx,cy,k,0
    if model=='RADIAL': f,cx,cy,k1,k2=params[:5]; return f,f,cx,cy,k1,k2
    raise SystemExit(f'camera model {model} is not handled (PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL)')
def undistort(x,y,K):
    fx,fy,cx,cy,k1,k2=K
    u=(x-cx)/fx; v=(y-cy)/fy
    un,vn=u,v
    for _ in range(20):
        r2=un*un+vn*vn; d=1+k1*r2+k2*r2*r2
        un=u/d; vn=v/d
    return un,vn
def solve3(A,b):
    M=[A[i][:]+[b[i]] for i in range(3)]
    for c in range(3):
        piv=max(range(c,3),key=lambda r:abs(M[r][c])); M[c],M[piv]=M[piv],M[c]
        for r in range(3):
            if r!=c:
                f=M[r][c]/M[c][c]
                for k in range(4): M[r][k]-=f*M[c][k]
    return [M[i][3]/M[i][i] for i in range(3)]
def triangulate(views):
    # views: list of (R,t,un,vn) normalized coords; min sum of squared algebraic residuals
    A=[[0]*3 for _ in range(3)]; b=[0]*3
    for R,t,u,v in views:
        for (w,row) in ((u,0),(v,1)):
            a=[w*R[2][j]-R[row][j] for j in range(3)]; c=-(w*t[2]-t[row])
            for i in range(3):
                b[i]+=a[i]*c
                for j in range(3): A[i][j]+=a[i]*a[j]
    X=solve3(A,b)
    # Gauss-Newton refinement on reprojection error (normalized)
    for _ in range(10):
        JtJ=[[0]*3 for _ in range(3)]; Jtr=[0]*3
        for R,t,u,v in views:
            Xc=[sum(R[i][j]*X[j] for j in range(3))+t[i] for i in range(3)]
            pu=Xc[0]/Xc[2]; pv=Xc[1]/Xc[2]
            for (p,meas,row) in ((pu,u,0),(pv,v,1)):
                r=p-meas
                J=[(R[row][j]*Xc[2]-Xc[row]*R[2][j])/(Xc[2]**2) for j in range(3)]
                for i in range(3):
                    Jtr[i]+=J[i]*r
                    for j in range(3): JtJ[i][j]+=J[i]*J[j]
        d=solve3(JtJ,[-x for x in Jtr]); X=[X[i]+d[i] for i in range(3)]
    return X
def reproj(views,X,K):
    errs=[]
    for R,t,u,v in views:
        Xc=[sum(R[i][j]*X[j] for j in range(3))+t[i] for i in range(3)]
        errs.append(math.hypot((Xc[0]/Xc[2]-u)*K[0],(Xc[1]/Xc[2]-v)*K[1]))
    return errs
def run(model, poses, tag, model_K):
    """Tracks and observations of `model`; cameras (and, unless `model_K`, intrinsics) of `poses`."""
    imgs=read_images(poses+'/images.txt'); cams=read_cams(poses+'/cameras.txt')
    ours=read_images(model+'/images.txt'); ourcams=read_cams(model+'/cameras.txt')
    tracks={}
    for name,(R,t,cid,obs) in ours.items():
        Ko=K_of(*ourcams[cid])
        for x,y,pid in obs:
            if pid>=0: tracks.setdefault(pid,[]).append((name,x,y))
    allerr=[]
    for pid,tr in tracks.items():
        views=[]
        for name,x,y in tr:
            R,t,cid,_=imgs[name]; K=K_of(*cams[cid]) if not model_K else K_of(*ourcams[ours[name][2]])
            un,vn=undistort(x,y,K); views.append((R,t,un,vn))
        if len(views)<2: continue
        X=triangulate(views); allerr+=reproj(views,X,K)
    allerr.sort(); n=len(allerr)
    print(tag, 'observations',n,'mean %.3f px median %.3f p90 %.3f'%(sum(allerr)/n, allerr[n//2], allerr[int(n*0.9)]))
if len(sys.argv) != 3:
    raise SystemExit(__doc__)
run(sys.argv[1], sys.argv[2], 'true cameras, true K:', False)
run(sys.argv[1], sys.argv[1], 'model cameras and K: ', True)
