"""Hand measurement of the visible extents in tests/data/realdata_boxes.json (run by hand, not by the tests).

See the JSON's "about" for the method; prints the extents and, for comparison, the crop's minimal box."""
import numpy as np, cv2, json
from manipercept.io import read_organized_pcd, open_frames
from manipercept.core import depth_to_point_map
from manipercept.estimate.obb import minimal_obb
R='/work/shared/realdata/'
scenes = {
 'milk': ('pcd', 'pcl_real_scenes/milk_cartoon_all_small_clorox.pcd', (250,300,600,400), {'detergent':(92,135,197,295),'milk_carton':(233,58,328,232),'bleach':(400,68,497,260)}),
 'mug': ('pcd', 'pcl_real_scenes/table_scene_mug_stereo_textured.pcd', (150,400,600,470), {'mug':(315,228,497,395)}),
 'grabber0': ('seq0', 'pcl_grabber_rgbd_sequence', (50,340,600,460), {'laptop':(130,143,382,322),'cardboard_box':(372,178,505,316)}),
}
def plane_of(p):
    c=p.mean(0); n=np.linalg.svd(p-c,full_matrices=False)[2][2]
    if n@c>0: n=-n
    return n, -n@c
for name,(kind,path,floor,boxes) in scenes.items():
    if kind=='pcd': pm,_=read_organized_pcd(R+path)
    else:
        f=list(open_frames(R+path))[int(kind[3:])]; pm=depth_to_point_map(f.depth,f.intrinsics)
    fx0,fy0,fx1,fy1=floor; fp=pm[fy0:fy1,fx0:fx1].reshape(-1,3); fp=fp[np.isfinite(fp[:,2])]
    n,d=plane_of(fp)
    for it in range(3):  # trim: refit on points within 1 cm
        r=fp@n+d; fp=fp[np.abs(r)<0.01]; n,d=plane_of(fp)
    print(name,'floor rms mm', np.sqrt(np.mean((fp@n+d)**2))*1e3)
    for lab,(x0,y0,x1,y1) in boxes.items():
        pmx=pm.copy()
        if lab=='mug': pmx[243:272,315:333]=np.nan  # stereo smear above the rim at the top-left, outside the wall
        if lab=='cardboard_box': pmx[:,:383]=np.nan  # the laptop's lid (its box ends at x = 382) shares the box's left edge
        p=pmx[y0:y1,x0:x1].reshape(-1,3); p=p[np.isfinite(p[:,2])]
        zc=np.nanmedian(pm[(y0+y1)//2-5:(y0+y1)//2+5,(x0+x1)//2-5:(x0+x1)//2+5,2])
        p=p[np.abs(p[:,2]-zc)<0.15]
        h=p@n+d; p=p[h>0.01]
        import open3d as o3d
        _,keep=o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p.astype(np.float64))).remove_statistical_outlier(20,2.0); p=p[np.asarray(keep)]; h=p@n+d
        if lab=='laptop':
            # lid plane from a hand-picked central patch of the lid; crop points within 2 cm of it
            lid=pm[190:280,180:330].reshape(-1,3); lid=lid[np.isfinite(lid[:,2])]
            c=lid.mean(0); V=np.linalg.svd(lid-c,full_matrices=False)[2]
            p=p[np.abs((p-c)@V[2])<0.02]
            c=p.mean(0); V=np.linalg.svd(p-c,full_matrices=False)[2]
            q=(p-c)@V.T; lo,hi=np.percentile(q,[0.5,99.5],axis=0); ext=hi-lo; how='principal axes of the crop'
        else:
            e1=np.cross(n,[1,0,0]); e1/=np.linalg.norm(e1); e2=np.cross(n,e1)
            xy=np.column_stack([p@e1,p@e2]).astype(np.float32)
            ang=np.radians(cv2.minAreaRect(xy)[2]); u=np.cos(ang)*e1+np.sin(ang)*e2; v=np.cross(n,u)
            lo,hi=np.percentile(np.column_stack([p@u,p@v]),[0.5,99.5],axis=0)
            ext=np.array([*(hi-lo), np.percentile(h,99.5)]); how='upright box on the floor plane'
        o=minimal_obb(p)
        print(f'  {lab:14s} n={len(p)} z_center={zc:.3f} extents_mm={np.sort(ext)[::-1].round(3)*1000} ({how}); crop OBB {np.sort(o.extent)[::-1].round(3)}')

from manipercept.io import read_cloud
mp,_=read_cloud(R+'pcl_real_scenes/milk.pcd'); print('milk model OBB', np.sort(minimal_obb(mp).extent)[::-1].round(3), len(mp))
